"""The paper's claims, checked against the runs in a database: numbers, intervals, verdicts.

Each run is reduced to a few numbers (``run_metrics``), chosen so that variants with
different episode lengths or reward weights can still be compared:

- ``final_return``: the smoothed return (mean of the last ``SMOOTHING_EPISODES``);
- ``reward_per_step``: return per control step over those episodes. The Ganesh et al.
  reward is about the forward speed in km/h when the car is aligned and centred, so this
  reads as "the speed the agent is rewarded for";
- ``steps_to_speed``: training steps until the rolling reward per step first reaches
  ``SPEED_KMH`` (40), i.e. until the agent drives at a sustained speed (learning speed;
  a run that never does counts as its whole budget);
- from the run's last periodic evaluation (deterministic policy, one lap per track):
  ``heldout_laps`` and ``train_laps`` (tracks lapped without leaving the road) and
  ``heldout_distance_m`` (mean metres before first leaving the road on the held-out
  tracks); ``heldout_distance_mean_m`` averages that over every evaluation point (how
  early the agent generalises);
- ``learned``: the final policy drove at least ``LEARNED_M`` metres without leaving the
  road on at least one training track.

A claim compares two variants (possibly of two experiments) on one metric. The
difference of the variants' means comes with a 95 % bootstrap interval over seeds (seeds
resampled with replacement within each variant). The verdict: **held** when the interval
lies on the side the claim says; **not held** when it lies on the other side (or, for "only
slightly different", outside a band of +-25 %); otherwise **not decidable** at this budget
and seed count.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd
from sqlalchemy import Engine

from torcs_lab.common.summaries import SMOOTHING_EPISODES
from torcs_lab.db import episodes_frame, evaluations_frame, list_runs

SPEED_KMH = 40.0
LEARNED_M = 1000.0
SIMILAR_BAND = 0.25
BOOTSTRAP_SAMPLES = 10_000

Better = Literal["higher", "lower", "similar"]
METRIC_COLUMNS = ["run_id", "run", "experiment", "variant", "seed", "steps", "episodes",
                  "final_return", "reward_per_step", "steps_to_speed", "reached_speed",
                  "heldout_laps", "heldout_tracks", "heldout_distance_m",
                  "heldout_distance_mean_m", "train_laps", "train_tracks", "learned",
                  "eval_step"]


def run_metrics(engine: Engine, experiments: Sequence[str] | None = None) -> pd.DataFrame:
    """One row of metrics per finished run (of ``experiments``, or all)."""
    runs = [r for r in list_runs(engine, status="done")
            if experiments is None or r.experiment in experiments]
    if not runs:
        return pd.DataFrame(columns=METRIC_COLUMNS)
    ep = episodes_frame(engine, [r.id for r in runs],
                        columns=("run_id", "index", "global_step", "episode_return", "length"))
    ev = evaluations_frame(engine, [r.id for r in runs])
    ev = ev[ev["step"].notna()]
    rows = []
    for r in runs:
        e = ep[ep.run_id == r.id]
        tail = e.tail(SMOOTHING_EPISODES)
        per_step = (e["episode_return"].rolling(SMOOTHING_EPISODES, min_periods=1).sum()
                    / e["length"].rolling(SMOOTHING_EPISODES, min_periods=1).sum())
        hit = np.flatnonzero(per_step.to_numpy() >= SPEED_KMH)
        steps_end = (e["global_step"] + e["length"]).to_numpy()
        held = set(r.config.eval_tracks)
        train = set(r.config.tracks)
        v = ev[ev.run_id == r.id]
        last = v[v["step"] == v["step"].max()] if len(v) else v
        lh, lt = last[last.track.isin(held)], last[last.track.isin(train)]
        per_point = v[v.track.isin(held)].groupby("step")["distance_before_offroad_m"].mean()
        rows.append({
            "run_id": r.id, "run": r.name, "experiment": r.experiment, "variant": r.variant,
            "seed": r.seed, "steps": r.steps_done, "episodes": r.n_episodes,
            "final_return": r.smoothed_return,
            "reward_per_step": float(tail["episode_return"].sum() / tail["length"].sum())
            if len(tail) else None,
            # a run that never gets there counts as its whole budget (a lower bound)
            "steps_to_speed": int(steps_end[hit[0]]) if hit.size else int(r.steps),
            "reached_speed": bool(hit.size),
            "heldout_laps": int((lh["laps"] >= 1).sum()) if len(lh) else None,
            "heldout_tracks": len(held),
            "heldout_distance_m": float(lh["distance_before_offroad_m"].mean())
            if len(lh) else None,
            "heldout_distance_mean_m": float(per_point.mean()) if len(per_point) else None,
            "train_laps": int((lt["laps"] >= 1).sum()) if len(lt) else None,
            "train_tracks": len(train),
            "learned": bool(len(lt) and ((lt["distance_before_offroad_m"] >= LEARNED_M)
                                         | (lt["laps"] >= 1)).any()),
            "eval_step": int(v["step"].max()) if len(v) else None,
        })
    return pd.DataFrame(rows, columns=METRIC_COLUMNS)


def bootstrap_diff(a: Sequence[float], b: Sequence[float], *, relative: bool = False,
                   samples: int = BOOTSTRAP_SAMPLES, seed: int = 0
                   ) -> tuple[float, float, float]:
    """mean(a) - mean(b) (or its ratio to |mean(b)| with ``relative``) and a 95 % percentile
    bootstrap interval, resampling each group's values with replacement."""
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.size == 0 or y.size == 0:
        raise ValueError("bootstrap_diff needs at least one value in each group")
    rng = np.random.default_rng(seed)
    mx = x[rng.integers(0, x.size, (samples, x.size))].mean(axis=1)
    my = y[rng.integers(0, y.size, (samples, y.size))].mean(axis=1)

    def stat(p: np.ndarray | float, q: np.ndarray | float) -> np.ndarray | float:
        return (p - q) / np.maximum(np.abs(q), 1e-9) if relative else p - q

    boot = stat(mx, my)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return float(stat(x.mean(), y.mean())), float(lo), float(hi)


@dataclass(frozen=True)
class Claim:
    """'``a`` is ``better`` than ``b`` on ``metric``' (a variant is (experiment, variant))."""

    key: str
    text: str
    section: str
    a: tuple[str, str]
    b: tuple[str, str]
    metric: str
    better: Better
    relative: bool = False


# The paper's claims (Sections 4-5). Figure 7 trains on g-track-1 alone with centre
# penalty 1 as its reference, which is Figure 3's one-track variant.
CLAIMS: tuple[Claim, ...] = (
    Claim("fig3-higher-maximum", "Training on 5 tracks reaches a higher return than on 1, "
          "without learning more slowly", "4.1, 5.1, Fig. 3",
          ("single-vs-multi-track", "five-tracks"), ("single-vs-multi-track", "one-track"),
          "reward_per_step", "higher"),
    Claim("fig3-overfitting", "Trained on one track the agent leaves unseen tracks almost at "
          "once; trained on five it covers the bigger part of most", "4.1, 5.1, Fig. 3",
          ("single-vs-multi-track", "five-tracks"), ("single-vs-multi-track", "one-track"),
          "heldout_distance_m", "higher"),
    Claim("fig4-growing-faster", "A growing episode length learns faster", "4.2, 5.1, Fig. 4",
          ("growing-episode", "growing"), ("growing-episode", "constant"),
          "steps_to_speed", "lower"),
    Claim("fig4-growing-better", "A growing episode length performs better", "4.2, 5.1, Fig. 4",
          ("growing-episode", "growing"), ("growing-episode", "constant"),
          "heldout_distance_mean_m", "higher"),
    Claim("fig5-half-similar", "Half of the sensors (16 inputs) changes performance only "
          "slightly", "4.3, 5.1, Fig. 5",
          ("all-vs-half-sensors", "half"), ("all-vs-half-sensors", "all"),
          "reward_per_step", "similar", relative=True),
    Claim("fig6-odd-faster", "Odd-indexed range finders learn faster than even-indexed ones",
          "4.3, 5.1, Fig. 6", ("odd-vs-even", "odd"), ("odd-vs-even", "even"),
          "steps_to_speed", "lower"),
    Claim("fig7-removed-poor", "Removing the centre penalty gives higher rewards but poor "
          "driving", "4.4, 5.1, Fig. 7",
          ("reward-center-penalty", "removed"), ("single-vs-multi-track", "one-track"),
          "heldout_distance_m", "lower"),
    Claim("fig7-halved-poor", "Halving the centre penalty gives higher rewards but poor "
          "driving", "4.4, 5.1, Fig. 7",
          ("reward-center-penalty", "halved"), ("single-vs-multi-track", "one-track"),
          "heldout_distance_m", "lower"),
    Claim("fig7-gradual-low", "Gradually reducing the centre penalty gives poor rewards",
          "4.4, 5.1, Fig. 7",
          ("reward-center-penalty", "gradual"), ("single-vs-multi-track", "one-track"),
          "reward_per_step", "lower"),
)


@dataclass(frozen=True)
class ClaimResult:
    claim: Claim
    a_values: list[float]
    b_values: list[float]
    diff: float | None
    lo: float | None
    hi: float | None
    verdict: str  # held, not held, not decidable, no data
    why: str


def _values(m: pd.DataFrame, ref: tuple[str, str], metric: str) -> list[float]:
    rows = m[(m.experiment == ref[0]) & (m.variant == ref[1])]
    return [float(v) for v in rows[metric] if v is not None and v == v]


def check_claim(claim: Claim, metrics: pd.DataFrame) -> ClaimResult:
    """The numbers and the verdict of one claim on ``run_metrics`` rows."""
    a, b = _values(metrics, claim.a, claim.metric), _values(metrics, claim.b, claim.metric)
    if not a or not b:
        missing = [f"{e}/{v}" for (e, v), vals in ((claim.a, a), (claim.b, b)) if not vals]
        return ClaimResult(claim, a, b, None, None, None, "no data",
                           f"no finished run with {claim.metric} for {', '.join(missing)}")
    relative = claim.relative or claim.better == "similar"
    diff, lo, hi = bootstrap_diff(a, b, relative=relative)
    if claim.better == "similar":
        band = SIMILAR_BAND
        if -band <= lo and hi <= band:
            verdict, why = "held", f"the interval lies within +-{band:.0%}"
        elif lo > band or hi < -band:
            verdict, why = "not held", f"the interval lies outside +-{band:.0%}"
        else:
            verdict, why = "not decidable", f"the interval crosses +-{band:.0%}"
    else:
        sign = 1.0 if claim.better == "higher" else -1.0
        if sign * lo > 0 and sign * hi > 0:
            verdict, why = "held", "the interval excludes 0 on the claimed side"
        elif sign * lo < 0 and sign * hi < 0:
            verdict, why = "not held", "the interval excludes 0 on the other side"
        else:
            verdict, why = "not decidable", "the interval includes 0"
    return ClaimResult(claim, a, b, diff, lo, hi, verdict, why)


def check_claims(engine: Engine, claims: Sequence[Claim] = CLAIMS) -> list[ClaimResult]:
    metrics = run_metrics(engine)
    return [check_claim(c, metrics) for c in claims]


def _num(v: float | None, relative: bool = False) -> str:
    if v is None or v != v:
        return "-"
    return f"{v:+.0%}" if relative else f"{v:,.4g}" if abs(v) < 1000 else f"{v:,.0f}"


def claims_markdown(results: Sequence[ClaimResult]) -> str:
    """The claims table (Markdown) for results/README.md."""
    lines = ["| claim (paper section) | metric | a: per seed | b: per seed | a - b [95 % CI] "
             "| verdict |", "|---|---|---|---|---|---|"]
    for r in results:
        c = r.claim
        rel = c.relative or c.better == "similar"
        ci = "-" if r.diff is None else \
            f"{_num(r.diff, rel)} [{_num(r.lo, rel)}, {_num(r.hi, rel)}]"
        lines.append(
            f"| {c.text} ({c.section}); a = {c.a[1]}, b = {c.b[1]} | {c.metric} "
            f"({'similar' if c.better == 'similar' else c.better + ' is better'}) "
            f"| {', '.join(_num(v) for v in r.a_values) or '-'} "
            f"| {', '.join(_num(v) for v in r.b_values) or '-'} | {ci} "
            f"| **{r.verdict}**: {r.why} |")
    return "\n".join(lines)
