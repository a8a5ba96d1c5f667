"""How well each variant's agents drive: one row per experiment variant, over its seeds.

The table of an ablation (issue #12): for each variant, from each finished run's periodic
evaluations (the deterministic policy, one lap per track, ``eval_every``):

- ``drivers``: seeds whose final agent *drives*: it laps at least ``DRIVES_SHARE`` of the
  run's training tracks without leaving the road (3 of 5 for the five-track experiments);
- ``train_laps`` / ``heldout_laps``: tracks the final agent lapped, per seed;
- ``lap_ratio``: the median, over every lap of the final agents of the variant, of the lap
  time over the best built-in robot's lap on that track in the same car (the ``baselines``
  of the same database; a lap on a track without a baseline does not count). A one-lap
  evaluation starts from the grid and the robots' best lap is their flying second lap, so
  the ratio counts the standing start against the agent (0.02-0.08x of the median on the
  beyond recipe's agents, results/README.md); ``torcs-lab drive --laps 2`` compares
  flying laps;
- ``steps_to_heldout_lap``: per seed, the training step of the first evaluation in which
  a held-out track was lapped (``None``: never), and its median over the seeds that did.

A variant whose runs have different step budgets gets one row per budget (its label
ending in the budget), so that seeds are only ever summed at the same budget.

Which agent of a seed is scored (``pick``): ``final``, the policy at the end of the run;
``train-best``, the policy at the evaluation mark that drove the *training* tracks best
(``torcs_lab.common.summaries.evaluation_score``: tracks lapped, then mean distance; the
first such mark), which the trainer keeps as the ``eval-best`` checkpoint; or
``train-fastest``, the fastest driver: of the marks whose agent drives (laps at least
``DRIVES_SHARE`` of the training tracks), the one with the lowest median lap time over the
robots' on the training tracks (the last such mark on a tie; no mark drives: the
``train-best`` one). ``train-best`` prefers the first mark that laps the most tracks, which
is often an early, slow driver (3.6x the robots' laps at 30,000 steps in runs 157-159);
``train-fastest`` trades tracks lapped above the drive line for lap time. DDPG's policy
gets better and worse again during a run; picking by the training tracks is model
selection that never looks at the held-out tracks, so their numbers stay a test.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

from sqlalchemy import Engine

from torcs_lab.common.summaries import evaluation_score
from torcs_lab.db import evaluations_frame, list_runs
from torcs_lab.db.results import best_baseline_lap

DRIVES_SHARE = 0.6  # 3 of 5 training tracks: the recipe's goal in issue #12
Pick = Literal["final", "train-best", "train-fastest"]
PICKS: tuple[str, ...] = get_args(Pick)


@dataclass
class SeedScore:
    """One finished run's outcome."""

    run: str
    seed: int
    steps: int
    train_laps: int
    train_tracks: int
    heldout_laps: int
    heldout_tracks: int
    lap_ratios: list[float]
    first_heldout_lap_step: int | None
    picked_step: int | None = None  # the evaluation mark whose agent is scored

    @property
    def drives(self) -> bool:
        return self.train_tracks > 0 and \
            self.train_laps >= math.ceil(DRIVES_SHARE * self.train_tracks)


@dataclass
class VariantScore:
    """A variant's row: its seeds and what they add up to."""

    experiment: str
    variant: str
    label: str
    seeds: list[SeedScore] = field(default_factory=list)

    @property
    def drivers(self) -> int:
        return sum(s.drives for s in self.seeds)

    @property
    def lap_ratio(self) -> float | None:
        ratios = [r for s in self.seeds for r in s.lap_ratios]
        return statistics.median(ratios) if ratios else None

    @property
    def steps_to_heldout_lap(self) -> float | None:
        steps = [s.first_heldout_lap_step for s in self.seeds
                 if s.first_heldout_lap_step is not None]
        return statistics.median(steps) if steps else None


def _lap_ratios(at: Any, car: str, ref_lap: Callable[[str, str], float | None]) -> list[float]:
    """Each evaluated track's best lap over the best built-in robot's lap there (a track
    without a lap or without a baseline gives none)."""
    ratios = []
    for track, times in zip(at["track"], at["lap_times_s"], strict=True):
        ref = ref_lap(track, car) if times else None
        if ref:
            ratios.append(float(min(times)) / ref)
    return ratios


def _picked_step(v: Any, train: set[str], pick: str, car: str,
                 ref_lap: Callable[[str, str], float | None]) -> Any:
    """The evaluation mark scored for one run's evaluations ``v`` (pandas); ``ref_lap``
    (track, car -> the robots' best lap) is read by ``train-fastest`` only."""
    steps = sorted(v["step"].unique())
    if pick == "final" or not steps:
        return steps[-1] if steps else None
    scored = []
    fastest = []
    for step in steps:
        at = v[(v["step"] == step) & v.track.isin(train)]
        if len(at):
            score = evaluation_score(list(at["laps"]), list(at["distance_before_offroad_m"]))
            scored.append((score, -step))
            if pick == "train-fastest" and score[0] >= math.ceil(DRIVES_SHARE * len(train)):
                ratios = _lap_ratios(at, car, ref_lap)
                if ratios:
                    fastest.append((statistics.median(ratios), -step))
    if pick == "train-fastest" and fastest:
        return -min(fastest)[1]
    return -max(scored)[1] if scored else steps[-1]


def scorecard(engine: Engine, experiments: Sequence[str],
              labels: dict[tuple[str, str], str] | None = None,
              pick: Pick = "final", variants: Sequence[str] | None = None,
              steps: int | None = None,
              seeds: Sequence[int] | None = None) -> list[VariantScore]:
    """The rows of ``experiments``' variants (in the order runs were created), from their
    finished runs; ``labels`` names variants (default: the variant's name); ``pick``: which
    agent of each seed (module docstring); ``variants``: only these rows, in this order (a
    name without a finished run raises ``ValueError``); ``steps``: only runs of this step
    budget (an ablation run at one budget beside earlier rows at another); ``seeds``: only
    runs of these seeds (a row's seeds run on one machine, beside others run elsewhere)."""
    if pick not in PICKS:
        raise ValueError(f"pick = {pick!r}; allowed: {', '.join(PICKS)}")
    runs = [r for r in list_runs(engine, status="done") if r.experiment in experiments]
    if steps is not None:
        budgets_found = sorted({r.steps for r in runs})
        runs = [r for r in runs if r.steps == steps]
        if not runs:
            raise ValueError(f"no finished run of {', '.join(experiments)} has a budget of "
                             f"{steps:,} steps; budgets with one: "
                             f"{', '.join(f'{b:,}' for b in budgets_found) or 'none'}")
    if seeds is not None:
        seeds_found = sorted({r.seed for r in runs})
        wanted = set(seeds)
        runs = [r for r in runs if r.seed in wanted]
        if not runs:
            raise ValueError(f"no finished run of {', '.join(experiments)} has seed "
                             f"{', '.join(map(str, seeds))}; seeds with one: "
                             f"{', '.join(map(str, seeds_found)) or 'none'}")
    order: dict[str, int] = {}
    if variants is not None:
        known = list(dict.fromkeys(r.variant for r in runs))
        unknown = [v for v in variants if v not in known]
        if unknown:
            raise ValueError(f"no finished run of variant {', '.join(map(repr, unknown))} in "
                             f"{', '.join(experiments)}; variants with one: {', '.join(known)}")
        order = {v: i for i, v in enumerate(variants)}
        runs = [r for r in runs if r.variant in order]
    ev = evaluations_frame(engine, [r.id for r in runs])
    ev = ev[ev["step"].notna()]
    best: dict[tuple[str, str], float | None] = {}

    def ref_lap(track: str, car: str) -> float | None:
        if (track, car) not in best:
            found = best_baseline_lap(engine, track, car)
            best[(track, car)] = found[1] if found else None
        return best[(track, car)]

    rows: dict[tuple[str, str, int], VariantScore] = {}
    # a variant run at several step budgets gets a row per budget, its label saying which
    budgets: dict[tuple[str, str], set[int]] = {}
    for r in runs:
        budgets.setdefault((r.experiment, r.variant), set()).add(r.steps)
    for r in sorted(runs, key=lambda r: (order.get(r.variant, 0),
                                         list(experiments).index(r.experiment), r.steps, r.id)):
        key = (r.experiment, r.variant)
        label = (labels or {}).get(key, r.variant)
        if len(budgets[key]) > 1:
            label = f"{label}, {r.steps:,} steps"
        row = rows.setdefault((*key, r.steps), VariantScore(r.experiment, r.variant, label))
        cfg = r.config
        held, train = set(cfg.eval_tracks), set(cfg.tracks)
        v = ev[ev.run_id == r.id]
        step = _picked_step(v, train, pick, cfg.car, ref_lap)
        last = v[v["step"] == step] if len(v) else v
        ratios = _lap_ratios(last, cfg.car, ref_lap)
        lapped_held = v[v.track.isin(held) & (v["laps"] >= 1)]
        row.seeds.append(SeedScore(
            run=r.name, seed=r.seed, steps=r.steps_done,
            train_laps=int(((last.track.isin(train)) & (last["laps"] >= 1)).sum()),
            train_tracks=len(train),
            heldout_laps=int(((last.track.isin(held)) & (last["laps"] >= 1)).sum()),
            heldout_tracks=len(held), lap_ratios=ratios,
            first_heldout_lap_step=int(lapped_held["step"].min()) if len(lapped_held)
            else None, picked_step=None if step is None else int(step)))
    for row in rows.values():  # "per seed" columns list the seeds in order, whatever the
        row.seeds.sort(key=lambda x: x.seed)  # order their runs were made in
    return list(rows.values())


def _ratio_cell(row: VariantScore) -> str:
    laps = sum(len(x.lap_ratios) for x in row.seeds)
    return f"{row.lap_ratio:.2f}x ({laps} lap{'s' if laps != 1 else ''})"


def _per_seed(values: Sequence[object]) -> str:
    return ", ".join(str(v) for v in values)


def scorecard_markdown(rows: Sequence[VariantScore], pick: Pick = "final") -> str:
    """The table for results/README.md: one row per variant, per-seed values listed (with
    a picked agent, also the step of each seed's scored agent)."""
    picked = pick != "final"
    lines = ["| variant | seeds | seeds that drive (>= 60 % of training tracks lapped) "
             "| training tracks lapped, per seed | held-out tracks lapped, per seed "
             "| median lap time / best built-in | steps to the first held-out lap, per seed "
             "(median) |" + (" agent at step, per seed |" if picked else ""),
             "|---|---|---|---|---|---|---|" + ("---|" if picked else "")]
    for row in rows:
        s = row.seeds
        ratio = "-" if row.lap_ratio is None else \
            _ratio_cell(row)
        firsts = [("never" if x.first_heldout_lap_step is None
                   else f"{x.first_heldout_lap_step:,}") for x in s]
        med = row.steps_to_heldout_lap
        lines.append(
            f"| {row.label} | {len(s)} | {row.drivers} of {len(s)} "
            f"| {_per_seed(f'{x.train_laps}/{x.train_tracks}' for x in s)} "
            f"| {_per_seed(f'{x.heldout_laps}/{x.heldout_tracks}' for x in s)} "
            f"| {ratio} | {_per_seed(firsts)}"
            f"{'' if med is None else f' ({med:,.0f})'} |"
            + (f" {_per_seed(f'{x.picked_step:,}' for x in s if x.picked_step is not None)} |"
               if picked else ""))
    return "\n".join(lines)


def scorecard_json(rows: Sequence[VariantScore]) -> list[dict[str, object]]:
    """The rows as plain data (``--json``)."""
    return [{"experiment": r.experiment, "variant": r.variant, "label": r.label,
             "seeds": len(r.seeds), "drivers": r.drivers, "lap_ratio": r.lap_ratio,
             "steps_to_heldout_lap": r.steps_to_heldout_lap,
             "runs": [{"run": s.run, "seed": s.seed, "steps": s.steps, "drives": s.drives,
                       "train_laps": s.train_laps, "train_tracks": s.train_tracks,
                       "heldout_laps": s.heldout_laps, "heldout_tracks": s.heldout_tracks,
                       "lap_ratios": s.lap_ratios,
                       "first_heldout_lap_step": s.first_heldout_lap_step,
                       "picked_step": s.picked_step}
                      for s in r.seeds]}
            for r in rows]
