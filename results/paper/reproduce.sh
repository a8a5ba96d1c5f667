#!/usr/bin/env bash
# The paper's five experiments (Figures 3-7) at 150,000 steps per run (3 % of the paper's
# 5M), 3 seeds each, two runs at a time, into one database. Every run evaluates its
# deterministic policy on the held-out and training tracks 5 times during training and at
# the end (eval_every, scaled with the budget). Runs whose config is identical to a run
# already done in another experiment (Figure 3's five-tracks = Figure 4's constant =
# Figure 5's all; Figure 5's half = Figure 6's even) are trained once and copied.
# 24 trainings of 150k steps: ~3 h on 2 cores (2026-12-15, Intel Xeon: 18 of them took ~2.5 h
# beside other work). --resume continues a batch that was stopped; finished runs are kept.
set -euo pipefail
cd "$(dirname "$0")/../.."
DB=sqlite:///results/paper/torcs-lab.db
for exp in single-vs-multi-track odd-vs-even growing-episode all-vs-half-sensors \
           reward-center-penalty; do
  torcs-lab run "$exp" --steps 150000 --workers 2 --resume --db "$DB"
done
# the yardstick: TORCS's own robots in the agents' car, 2 laps on every track used
torcs-lab baseline --driver berniw,inferno --laps 2 --db "$DB" \
  --tracks g-track-1,forza,aalborg,alpine-1,wheel-1,g-track-2,e-track-3,ruudskogen,street-1
torcs-lab report --all --db "$DB" --out-dir results/paper
torcs-lab claims --db "$DB"
torcs-lab scorecard single-vs-multi-track growing-episode all-vs-half-sensors odd-vs-even \
  reward-center-penalty --db "$DB"
# the claim the paper did not measure: training cost with 29, 16 and 15 inputs
torcs-lab bench inputs
