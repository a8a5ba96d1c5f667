"""Claims: the bootstrap interval and the verdict rules, on hand-made numbers, and the
per-run metrics on a real (committed) database."""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd
import pytest

from torcs_lab import db
from torcs_lab.plots.claims import (
    CLAIMS,
    Claim,
    bootstrap_diff,
    check_claim,
    claims_markdown,
    run_metrics,
)

SNAPSHOT = Path(__file__).parents[2] / "results" / "odd-vs-even" / "torcs-lab.db"


def test_bootstrap_interval_brackets_the_difference() -> None:
    d, lo, hi = bootstrap_diff([10.0, 11.0, 12.0], [1.0, 2.0, 3.0])
    assert d == pytest.approx(9.0) and 7.0 <= lo <= d <= hi <= 11.0
    same = bootstrap_diff([5.0, 5.0], [5.0])
    assert same == (0.0, 0.0, 0.0)
    r, rlo, rhi = bootstrap_diff([11.0, 11.0], [10.0, 10.0], relative=True)
    assert r == pytest.approx(0.1) and rlo == pytest.approx(0.1) and rhi == pytest.approx(0.1)
    with pytest.raises(ValueError):
        bootstrap_diff([], [1.0])


def _metrics(a: list[float], b: list[float], metric: str = "m") -> pd.DataFrame:
    rows = [{"experiment": "e", "variant": "a", "seed": i, metric: v} for i, v in enumerate(a)]
    rows += [{"experiment": "e", "variant": "b", "seed": i, metric: v} for i, v in enumerate(b)]
    return pd.DataFrame(rows)


@pytest.mark.parametrize(("better", "a", "b", "verdict"), [
    ("higher", [10, 11, 12], [1, 2, 3], "held"),
    ("higher", [1, 2, 3], [10, 11, 12], "not held"),
    ("higher", [1, 10, 20], [5, 9, 12], "not decidable"),
    ("lower", [1, 2, 3], [10, 11, 12], "held"),
    ("similar", [100, 101, 102], [100, 102, 101], "held"),
    ("similar", [200, 210, 220], [100, 101, 102], "not held"),
    ("similar", [50, 100, 200], [100, 101, 102], "not decidable"),
])
def test_verdicts(better: str, a: list[float], b: list[float], verdict: str) -> None:
    claim = Claim("k", "t", "s", ("e", "a"), ("e", "b"), "m", better)  # type: ignore[arg-type]
    assert check_claim(claim, _metrics(a, b)).verdict == verdict


def test_missing_variant_is_no_data() -> None:
    claim = Claim("k", "t", "s", ("e", "a"), ("e", "zzz"), "m", "higher")
    r = check_claim(claim, _metrics([1.0], [2.0]))
    assert r.verdict == "no data" and "e/zzz" in r.why


def test_metrics_of_real_runs_and_the_table(tmp_path: Path) -> None:
    path = tmp_path / "ove.db"
    shutil.copy(SNAPSHOT, path)
    engine = db.open_engine(f"sqlite:///{path}")
    m = run_metrics(engine)
    assert list(m["run"]) == ["run1", "run2", "run3", "run4"]
    # smoothed return equals the last-20 mean reported in results/README.md
    assert m.loc[m.run == "run3", "final_return"].item() == pytest.approx(115_981, abs=1)
    # these runs predate periodic evaluation: no evaluation metrics
    assert m["heldout_laps"].isna().all() and m["eval_step"].isna().all()
    # a run that never reached the speed counts as its whole budget
    slow = m[~m.reached_speed]
    assert (slow["steps_to_speed"] == slow["steps"]).all()
    assert (m.loc[m.reached_speed, "steps_to_speed"] < m.loc[m.reached_speed, "steps"]).all()
    results = [check_claim(c, m) for c in CLAIMS]
    odd = next(r for r in results if r.claim.key == "fig6-odd-faster")
    assert len(odd.a_values) == 2 and odd.verdict in ("held", "not held", "not decidable")
    assert [r.verdict for r in results if r.claim.key != "fig6-odd-faster"] == \
        ["no data"] * (len(CLAIMS) - 1)
    table = claims_markdown(results)
    assert table.count("\n") == len(CLAIMS) + 1 and "fig" not in table.split("\n")[0]
