"""Issue 10's targets from one tools/bench-issue10.sh folder: the rows docs/benchmarks.md quotes.

    .venv/bin/python tools/bench_issue10_summary.py docs/bench-2026-12-22

Every ratio here pairs figures of the same call (or of one pair of alternated calls), as the
issue asks; the medians over calls come last.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path


def _load(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def main(folder: Path) -> int:
    lscpu = dict(line.split(":", 1) for line in (folder / "lscpu.txt").read_text().splitlines()
                 if ":" in line)
    field = {key.strip(): value.strip() for key, value in lscpu.items()}.get
    print(f"{folder}: {field('Model name', '?')}, family/model "
          f"{field('CPU family', '?')}/{field('Model', '?')}")

    print("\nbench update (batch 32): call, ms/update, floor ms (gemm + adam + target), "
          "overhead_vs_floor (medians | paired median), ours/SB3 (medians | paired median)")
    t1_overheads, t1_sb3 = [], []
    for path in sorted(folder.glob("update-t*.json")):
        d = _load(path)
        if d is None:
            print(f"  {path.name}: no result")
            continue
        paired = d.get("paired", {})
        print(f"  {path.stem}: {d['ms_per_update']:.3f} ms, floor {d['floor_ms']:.3f} "
              f"({d['gemm_floor_ms']:.3f} + {d['adam_floor_ms']:.3f} + "
              f"{d['target_floor_ms']:.3f}), {d['overhead_vs_floor']:.2f} | "
              f"{paired.get('overhead_vs_floor', float('nan')):.2f}, "
              f"{d['ratio_vs_sb3']:.2f}x | {paired.get('ratio_vs_sb3', float('nan')):.2f}x")
        if path.stem.startswith("update-t1"):
            t1_overheads.append(d["overhead_vs_floor"])
            t1_sb3.append(d["ratio_vs_sb3"])

    print("\nbench train, one run (pairs: pre-#10 first): before, after (default), ratio; "
          "after's interleaved thread/learner, inline/learner")
    ratios = []
    for before_path in sorted(folder.glob("e2e-before-*.json")):
        i = before_path.stem.rsplit("-", 1)[1]
        before, after = _load(before_path), _load(folder / f"e2e-after-{i}.json")
        if before is None or after is None:
            print(f"  pair {i}: incomplete")
            continue
        ratio = after["steps_per_s"] / before["steps_per_s"]
        ratios.append(ratio)
        inter = after.get("interleaved") or {}
        print(f"  pair {i}: {before['steps_per_s']:.1f}, {after['steps_per_s']:.1f}, "
              f"{ratio:.2f}x; {inter.get('thread_vs_learner', float('nan')):.3f}, "
              f"{inter.get('inline_vs_learner', float('nan')):.3f}")
    runs2 = _load(folder / "e2e-after-runs2.json")
    if runs2 is not None and runs2.get("parallel_ratio") is not None:
        print(f"  2 runs in parallel: {runs2['parallel_steps_per_s']:.1f} steps/s, "
              f"{runs2['parallel_ratio']:.2f}x that call's single run "
              f"({runs2['steps_per_s']:.1f})")

    print("\ntargets (medians over calls):")
    if t1_overheads:
        print(f"  overhead_vs_floor at 1 thread <= 1.3: {statistics.median(t1_overheads):.2f} "
              f"(calls {', '.join(f'{x:.2f}' for x in t1_overheads)})")
        print(f"  ours/SB3 at 1 thread >= 3x: {statistics.median(t1_sb3):.2f}x "
              f"(calls {', '.join(f'{x:.2f}' for x in t1_sb3)})")
    if ratios:
        print(f"  end to end >= 1.7x the pre-#10 code: {statistics.median(ratios):.2f}x "
              f"(pairs {', '.join(f'{x:.2f}' for x in ratios)})")
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    sys.exit(main(Path(sys.argv[1])))
