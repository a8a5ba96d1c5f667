#!/usr/bin/env bash
# The beyond-the-paper runs of results/beyond/torcs-lab.db (2026-12-15, Intel Xeon, 2 cores,
# one run at a time beside the paper batch): the recipe with 3 seeds and one seed of each
# variant, at 150,000 steps per run (half of experiments.toml's 300,000; --steps scales the
# evaluation interval with it), then the yardstick, the figure, the table and the agents.
set -euo pipefail
cd "$(dirname "$0")/../.."
DB=sqlite:///results/beyond/torcs-lab.db
run() { torcs-lab run beyond "$@" --steps 150000 --workers 1 --resume --db "$DB"; }
run --variant recipe --seeds 0,1,2
for v in no-early-end crash-cost td3 brake-noise no-reward-scale; do run --variant "$v" --seeds 0; done
# still to run: --variant no-low-rate (50 Hz), seeds 1-2 of every variant, the 300k budget
torcs-lab baseline --driver berniw,inferno --laps 2 --db "$DB" \
  --tracks g-track-1,forza,aalborg,alpine-1,wheel-1,g-track-2,e-track-3,ruudskogen,street-1
torcs-lab report --experiment beyond --db "$DB" --out-dir results/beyond
torcs-lab scorecard beyond --db "$DB"
# each run's final agent as a small file; the run names are those of the committed database
# (trained in the order recipe s0, no-early-end, crash-cost, td3, recipe s1, brake-noise,
# recipe s2, no-reward-scale): a fresh database numbers them as this script runs them
for spec in run1:recipe-s0 run5:recipe-s1 run7:recipe-s2 run4:td3-s0 run6:brake-noise-s0 \
            run3:crash-cost-s0 run8:no-reward-scale-s0; do
  torcs-lab export-agent "${spec%%:*}" --checkpoint latest --db "$DB" \
    -o "results/beyond/${spec##*:}.agent.pt"
done
