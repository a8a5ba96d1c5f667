#!/usr/bin/env bash
# The beyond-the-paper runs of results/beyond/torcs-lab.db, mostly at 150,000 steps per run
# (half of experiments.toml's 300,000; --steps scales the evaluation interval with it), one
# or two at a time on a 2-core machine: 2026-12-15 (Intel Xeon) runs 1-8, 2026-12-16 (AMD
# EPYC Zen 1) runs 9-40 (25-34 at the full 300,000), 2026-12-17 (AMD EPYC family 23 model
# 49, Zen 2 by its model number) runs 41-68, 2026-12-20 (AMD EPYC family 26) runs 69 on: the
# final recipe and its ablation, at 300,000 from run 73. Then the yardstick, the figures, the
# tables and the agents.
set -euo pipefail
cd "$(dirname "$0")/../.."
DB=sqlite:///results/beyond/torcs-lab.db
run() { torcs-lab run beyond "$@" --steps 150000 --workers 1 --resume --db "$DB"; }
# the three picks' scorecards of variants at 300,000 steps: picks SEEDS -v VARIANT ...
picks() {
  local seeds=$1
  shift
  for pick in final train-best train-fastest; do
    torcs-lab scorecard beyond --steps 300000 "$@" --seeds "$seeds" --pick "$pick" --db "$DB"
  done
}
# the 11 installed road tracks that no config names
UNNAMED=alpine-2,brondehach,corkscrew,e-track-1,e-track-2,e-track-4,e-track-6,eroad,g-track-3,ole-road-1,wheel-2
# agent files and their drives on $UNNAMED: unnamed_drives CHECKPOINT RUN:NAME ...
unnamed_drives() {
  local checkpoint=$1 spec
  shift
  for spec in "$@"; do
    torcs-lab export-agent "${spec%%:*}" --checkpoint "$checkpoint" --db "$DB" \
      -o "results/beyond/${spec##*:}.agent.pt"
    torcs-lab drive --agent "results/beyond/${spec##*:}.agent.pt" --track "$UNNAMED" --json \
      --db "$DB" > "results/beyond/${spec##*:}-unnamed-road-tracks.jsonl"
  done
}
# 2026-12-15
run --variant recipe --seeds 0,1,2
for v in no-early-end crash-cost td3 brake-noise no-reward-scale; do run --variant "$v" --seeds 0; done
# 2026-12-16 (one-pedal, seeds 0-1, was cancelled at ~65,000 steps: runs 9-10)
run --variant one-pedal-lift --seeds 0,1,2
run --variant no-reward-scale --seeds 1,2
run --variant no-low-rate --seeds 0
run --variant one-pedal-demo --seeds 0,1,2
run --variant unscaled-one-pedal --seeds 0,1,2
run --variant no-early-end --seeds 1,2
torcs-lab run beyond --variant unscaled-one-pedal --seeds 2 --workers 1 --db "$DB"   # 300k steps
torcs-lab run beyond --variant one-pedal-demo --seeds 0 --workers 1 --db "$DB"       # 300k steps
# 2026-12-16 evening (AMD EPYC Zen 1, runs 27-34), all at 300k steps, two at a time
torcs-lab run beyond --variant unscaled-one-pedal-full-replay --seeds 0,1 --workers 2 --db "$DB"
torcs-lab run beyond --variant unscaled-one-pedal-preact --seeds 0,1 --workers 2 --db "$DB"
torcs-lab run beyond --variant unscaled-one-pedal-preact --seeds 2 --workers 1 --db "$DB"
torcs-lab run beyond --variant unscaled-one-pedal-full-replay --seeds 2 --workers 1 --db "$DB"
torcs-lab run beyond --variant unscaled-one-pedal --seeds 0,1 --workers 2 --db "$DB"
run --variant crash-cost --variant brake-noise --seeds 1,2   # runs 35-38, 150k
run --variant no-low-rate --seeds 1,2                        # runs 39-40, 150k
# 2026-12-17 (AMD EPYC family 23 model 49, session 6)
run --variant td3 --seeds 1,2                                # runs 41-42, 150k
run --variant unscaled-one-pedal-steer-limit --variant unscaled-one-pedal-5step-steer-limit \
    --variant unscaled-one-pedal-5step --seeds 0,1,2        # runs 43-51, 150k (runs 52-54,
                                                             # steer-limit-preact, cancelled)
run --variant unscaled-5step --variant one-pedal-5step --seeds 0,1,2   # runs 55-60, 150k
run --variant unscaled-5step-preact --seeds 2,0                        # runs 61-62, 150k
run --variant unscaled-5step --seeds 3,4                               # runs 63-64, 150k
run --variant unscaled-one-pedal-5step --seeds 3,4                     # runs 65-66, 150k
run --variant unscaled-5step-no-early-end --variant unscaled-5step-50hz --seeds 0   # runs 67-68
# 2026-12-20 (AMD EPYC family 26): the final recipe and its ablation. Runs 69-72 at 150k
# (the recipe's seeds 1, 0, 2 and unscaled-invert seed 0), then everything at the full
# 300,000 steps (experiments.toml's budget), two at a time
run --variant unscaled-5step-invert --seeds 1,0,2 && run --variant unscaled-invert --seeds 0
torcs-lab run beyond --seeds 0,1,2 --workers 2 --db "$DB"      # the final recipe, runs 73-75
for s in 0 1 2; do                                             # its ablation, runs 76 on
  torcs-lab run beyond --variant unscaled-5step --variant unscaled-invert \
    --variant scaled-5step-invert --variant unscaled-5step-invert-no-early-end \
    --variant unscaled-5step-invert-50hz --seeds "$s" --workers 2 --db "$DB"
done
torcs-lab run beyond --variant paper --seeds 0,1,2 --workers 2 --db "$DB"   # runs 91-93
# a candidate beside the ablation (2026-12-21): half the centre penalty, runs 94-96
torcs-lab run beyond --variant unscaled-5step-invert-half-centre --seeds 0,1,2 --workers 2 \
  --db "$DB"
# three more (2026-12-21): sensor noise (runs 97-99), learning-rate decay (100-102; run103,
# its seed 3, was stopped at 140,695 steps), mirrored replay (104-106)
for v in unscaled-5step-invert-noisy-sensors unscaled-5step-invert-lr-decay \
    unscaled-5step-invert-mirrored; do
  torcs-lab run beyond --variant "$v" --seeds 0,1,2 --workers 2 --db "$DB"
done
# 2026-12-21, later (AMD EPYC Zen 3): the recipe + crash cost (runs 107-108, stopped at
# ~120,000 steps: both stood still; run109 cancelled), + random starts (runs 110-114),
# and the recipe's seeds 3-5 on the same machine (115-116; run117, seed 5, was stopped at
# 29,353 steps to fit the session)
torcs-lab run beyond --variant unscaled-5step-invert-crash-cost --seeds 0,1,2 --workers 2 \
  --db "$DB"
torcs-lab run beyond --variant unscaled-5step-invert-random-start --seeds 0,1,2,3,4 \
  --workers 2 --db "$DB"
torcs-lab run beyond --variant unscaled-5step-invert --seeds 3,4,5 --workers 2 --db "$DB"
for p in final train-best; do
  torcs-lab scorecard beyond --steps 300000 -v unscaled-5step-invert-random-start \
    -v unscaled-5step-invert --seeds 0,1,2 --pick "$p" --db "$DB"
  torcs-lab scorecard beyond --steps 300000 -v unscaled-5step-invert-random-start \
    --pick "$p" --db "$DB"
  torcs-lab scorecard beyond --steps 300000 -v unscaled-5step-invert --seeds 3,4 \
    --pick "$p" --db "$DB"
done
torcs-lab report --experiment beyond --steps 300000 -v unscaled-5step-invert \
  -v unscaled-5step-invert-random-start --name beyond-random-start --db "$DB" \
  --out-dir results/beyond
unnamed_drives latest run110:random-start-s0 run111:random-start-s1 run112:random-start-s2
# 2026-12-21, later still (Zen 3): random starts + half the centre penalty (runs 118-120,
# three at a time), and every final agent driven two laps a track, for flying laps
torcs-lab run beyond --variant unscaled-5step-invert-random-start-half-centre --seeds 0,1,2 \
  --workers 3 --db "$DB"
torcs-lab run beyond --variant unscaled-5step-invert-random-start-lr-decay --seeds 0,1,2 \
  --workers 3 --db "$DB"
torcs-lab scorecard beyond --steps 300000 -v unscaled-5step-invert-random-start-lr-decay \
  -v unscaled-5step-invert-random-start-half-centre -v unscaled-5step-invert-random-start \
  -v unscaled-5step-invert-lr-decay --seeds 0,1,2 --db "$DB"
NINE=g-track-1,forza,aalborg,alpine-1,wheel-1,g-track-2,e-track-3,ruudskogen,street-1
mkdir -p results/beyond/flying-laps
for a in final-recipe-s0 final-recipe-s1 final-recipe-s2 random-start-s0 random-start-s1 \
         random-start-s2; do
  torcs-lab drive --agent "results/beyond/$a.agent.pt" --track "$NINE" --laps 2 --json \
    --db "$DB" > "results/beyond/flying-laps/$a.jsonl"
done
TMP=$(mktemp -d)
# flying_laps RUN NAME CHECKPOINT: RUN's agent at CHECKPOINT (latest or eval-best), exported
# to $TMP/a.agent.pt, driven two laps on each of the nine tracks
flying_laps() {
  torcs-lab export-agent "$1" --checkpoint "$3" --db "$DB" -o "$TMP/a.agent.pt"
  torcs-lab drive --agent "$TMP/a.agent.pt" --track "$NINE" --laps 2 --json --db "$DB" \
    > "results/beyond/flying-laps/$2-$1$([ "$3" = eval-best ] && echo -eval-best).jsonl"
}
for spec in run113:random-start-s3 run114:random-start-s4 run115:final-recipe-s3 \
            run116:final-recipe-s4; do  # their final agents, exported for the drive only
  flying_laps "${spec%%:*}" "${spec##*:}" latest
done
# 2026-12-21, session 5 (AMD EPYC Zen 4): random starts with the centre penalty lowered
# late, over episodes (runs 124-126) and over steps (runs 127-129), three at a time, and
# their final agents driven two laps a track
torcs-lab run beyond --variant unscaled-5step-invert-random-start-late-half-centre \
  --seeds 0,1,2 --workers 3 --db "$DB"
torcs-lab run beyond --variant unscaled-5step-invert-random-start-centre-falls \
  --seeds 0,1,2 --workers 3 --db "$DB"
torcs-lab scorecard beyond --steps 300000 -v unscaled-5step-invert-random-start-centre-falls \
  -v unscaled-5step-invert-random-start-late-half-centre -v unscaled-5step-invert-random-start \
  --seeds 0,1,2 --db "$DB"
for spec in run124:random-start-late-half-centre-s0 run125:random-start-late-half-centre-s1 \
            run126:random-start-late-half-centre-s2 run127:random-start-centre-falls-s0 \
            run128:random-start-centre-falls-s1 run129:random-start-centre-falls-s2; do
  flying_laps "${spec%%:*}" "${spec##*:}" latest
done
# the recipe's seeds 5-7 on the same Zen 4 machine (runs 117 (restarted), 130, 131)
torcs-lab run beyond --seeds 5,6,7 --workers 3 --db "$DB"
for spec in run117:final-recipe-s5 run130:final-recipe-s6 run131:final-recipe-s7; do
  flying_laps "${spec%%:*}" "${spec##*:}" latest
done
# 2026-12-21, session 6 (Zen 4): random starts on the recipe's seeds 5-7 (runs 132-134)
torcs-lab run beyond --variant unscaled-5step-invert-random-start --seeds 5,6,7 --workers 3 \
  --db "$DB"
torcs-lab scorecard beyond --steps 300000 -v unscaled-5step-invert-random-start \
  -v unscaled-5step-invert --seeds 0,1,2,3,4,5,6,7 --db "$DB"
# the discount matched to the control rate (runs 135-137, 141-143): final agents and the
# agents picked on the training tracks driven two laps a track, the picked ones of seeds 1-2
# on the 11 road tracks no config names
for g in 95 98; do
  torcs-lab run beyond --variant "unscaled-5step-invert-random-start-gamma-$g" --seeds 0,1,2 \
    --workers 3 --db "$DB"
done
torcs-lab scorecard beyond --steps 300000 -v unscaled-5step-invert-random-start-gamma-98 \
  -v unscaled-5step-invert-random-start-gamma-95 \
  -v unscaled-5step-invert-random-start-late-half-centre --seeds 0,1,2 --db "$DB"
torcs-lab scorecard beyond --steps 300000 -v unscaled-5step-invert-random-start-gamma-98 \
  --seeds 0,1,2 --pick train-best --db "$DB"
for spec in run135:random-start-gamma-95-s0 run136:random-start-gamma-95-s1 \
            run137:random-start-gamma-95-s2 run141:random-start-gamma-98-s0 \
            run142:random-start-gamma-98-s1 run143:random-start-gamma-98-s2; do
  flying_laps "${spec%%:*}" "${spec##*:}" latest
done
for spec in run141:random-start-gamma-98-s0 run142:random-start-gamma-98-s1 \
            run143:random-start-gamma-98-s2; do
  flying_laps "${spec%%:*}" "${spec##*:}" eval-best
  [ "${spec%%:*}" = run141 ] || torcs-lab drive --agent "$TMP/a.agent.pt" --track "$UNNAMED" \
    --json --db "$DB" > "results/beyond/${spec##*:}-unnamed-road-tracks.jsonl"
done
# gamma 0.98 on seeds 5-7 (runs 144-146)
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-98 --seeds 5,6,7 \
  --workers 3 --db "$DB"
for pick in final train-best; do
  torcs-lab scorecard beyond --steps 300000 -v unscaled-5step-invert-random-start-gamma-98 \
    --seeds 0,1,2,5,6,7 --pick "$pick" --db "$DB"
done
for spec in run144:random-start-gamma-98-s5 run145:random-start-gamma-98-s6 \
            run146:random-start-gamma-98-s7; do
  for ckpt in latest eval-best; do flying_laps "${spec%%:*}" "${spec##*:}" "$ckpt"; done
done
# the two fastest picked gamma-0.98 agents as small files
for spec in run142:random-start-gamma-98-s1 run143:random-start-gamma-98-s2; do
  torcs-lab export-agent "${spec%%:*}" --checkpoint eval-best --db "$DB" \
    -o "results/beyond/${spec##*:}.agent.pt"
done
# the actor's weight average as the evaluated policy (runs 147-149; their training is
# gamma-98's runs 141-143, bitwise)
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-98-average \
  --seeds 0,1,2 --workers 3 --db "$DB"
for pick in final train-best; do
  torcs-lab scorecard beyond --steps 300000 -v unscaled-5step-invert-random-start-gamma-98-average \
    -v unscaled-5step-invert-random-start-gamma-98 --seeds 0,1,2 --pick "$pick" --db "$DB"
done
# 2026-12-22 (AMD EPYC Zen 3): twin critics on the gamma 0.98 base (runs 150-152, 155-156),
# beside gamma 0.98's seeds 3-4 on the same machine (runs 153-154), five at a time
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-98-twin-critics \
  --seeds 0,1,2 --workers 3 --db "$DB"
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-98 --seeds 3,4 \
  --workers 2 --db "$DB"
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-98-twin-critics \
  --seeds 3,4 --workers 2 --db "$DB"
for pick in final train-best; do
  torcs-lab scorecard beyond --steps 300000 \
    -v unscaled-5step-invert-random-start-gamma-98-twin-critics \
    -v unscaled-5step-invert-random-start-gamma-98 --seeds 0,1,2,3,4 --pick "$pick" --db "$DB"
done
# twin critics' seed 0, picked on the training tracks (180,117 steps): the agent file, and
# its drive on the 11 road tracks no config names
unnamed_drives eval-best run150:random-start-gamma-98-twin-s0
# 2026-12-22 (AMD EPYC Zen 1): random starts at discount 0.985 (runs 157-159), three at a time
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985 --seeds 0,1,2 \
  --workers 3 --db "$DB"
for pick in final train-best; do
  torcs-lab scorecard beyond --steps 300000 -v unscaled-5step-invert-random-start-gamma-985 \
    --seeds 0,1,2 --pick "$pick" --db "$DB"
done
# 2026-12-22, AMD EPYC Zen 3: the picks over the 300k rows, and a speed limit rising over
# the run (runs 160-162); its train-best picks are the runs' eval-best checkpoints
for pick in final train-best train-fastest; do
  torcs-lab scorecard beyond --steps 300000 -v unscaled-5step-invert \
    -v unscaled-5step-invert-random-start -v unscaled-5step-invert-random-start-gamma-98 \
    -v unscaled-5step-invert-random-start-gamma-985 \
    -v unscaled-5step-invert-random-start-centre-falls \
    -v unscaled-5step-invert-random-start-late-half-centre \
    -v unscaled-5step-invert-random-start-gamma-98-average \
    -v unscaled-5step-invert-random-start-gamma-98-twin-critics -v paper \
    --pick "$pick" --db "$DB"
done
torcs-lab run beyond --variant unscaled-5step-invert-random-start-rising-speed-limit \
  --seeds 0,1,2 --workers 3 --db "$DB"
picks 0,1,2 -v unscaled-5step-invert-random-start-rising-speed-limit
torcs-lab run beyond --variant unscaled-5step-invert-random-start-rising-speed-limit \
  --seeds 3,4,5 --workers 3 --db "$DB"
for pick in final train-best train-fastest; do
  torcs-lab scorecard beyond --steps 300000 \
    -v unscaled-5step-invert-random-start-rising-speed-limit --pick "$pick" --db "$DB"
done
unnamed_drives eval-best run160:rising-speed-limit-s0 run161:rising-speed-limit-s1 \
  run162:rising-speed-limit-s2 run166:rising-speed-limit-s3 \
  run167:rising-speed-limit-s4 run168:rising-speed-limit-s5
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-995 --seeds 0,1,2 \
  --workers 3 --db "$DB"
picks 0,1,2 -v unscaled-5step-invert-random-start-gamma-995
torcs-lab report --experiment beyond --steps 300000 -v unscaled-5step-invert-random-start \
  -v unscaled-5step-invert-random-start-rising-speed-limit \
  -v unscaled-5step-invert-random-start-gamma-995 --name beyond-speed-limit --db "$DB" \
  --out-dir results/beyond
torcs-lab run beyond --variant unscaled-5step-invert-random-start-slow-speed-limit --seeds 0,1,2 \
  --workers 3 --db "$DB"
picks 0,1,2 -v unscaled-5step-invert-random-start-slow-speed-limit
torcs-lab run beyond --variant unscaled-5step-invert-random-start-earned-speed-limit \
  --seeds 0,1,2 --workers 3 --db "$DB"
picks 0,1,2 -v unscaled-5step-invert-random-start-earned-speed-limit
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-noise-floor \
  --seeds 0,1,2 --workers 3 --db "$DB"
picks 0,1,2 -v unscaled-5step-invert-random-start-gamma-985-noise-floor
unnamed_drives latest run177:gamma-985-noise-floor-s2
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-delayed-smoothed \
  --seeds 0,1,2 --workers 3 --db "$DB"
picks 0,1,2 -v unscaled-5step-invert-random-start-gamma-985-delayed-smoothed
torcs-lab report --experiment beyond --steps 300000 -v unscaled-5step-invert-random-start \
  -v unscaled-5step-invert-random-start-slow-speed-limit \
  -v unscaled-5step-invert-random-start-earned-speed-limit \
  -v unscaled-5step-invert-random-start-gamma-985 \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor \
  -v unscaled-5step-invert-random-start-gamma-985-delayed-smoothed --name beyond-late-arc \
  --db "$DB" --out-dir results/beyond
# 2026-12-24 (AMD EPYC Zen 3)
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-noise-floor \
  --seeds 3,4,5 --workers 3 --db "$DB"
picks 0,1,2,3,4,5 -v unscaled-5step-invert-random-start-gamma-985-noise-floor
# 2026-12-24 (AMD EPYC Zen 3): the crash memory on the noise floor's base
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay \
  --seeds 0,1,2 --workers 3 --db "$DB"
picks 0,1,2 -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay
unnamed_drives latest run184:crash-memory-s0 run185:crash-memory-s1 run186:crash-memory-s2
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay \
  --seeds 3,4,5 --workers 3 --db "$DB"
picks 0,1,2,3,4,5 -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay
unnamed_drives latest run187:crash-memory-s3 run188:crash-memory-s4 run189:crash-memory-s5
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-crash-replay \
  --seeds 0,1,2 --workers 3 --db "$DB"
picks 0,1,2 -v unscaled-5step-invert-random-start-gamma-985-crash-replay
torcs-lab report --experiment beyond --steps 300000 \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay \
  -v unscaled-5step-invert-random-start-gamma-985-crash-replay \
  --name beyond-crash-memory --db "$DB" --out-dir results/beyond
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-tenth \
  --seeds 0,1,2 --workers 3 --db "$DB"
picks 0,1,2 -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-tenth
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-98-noise-floor-crash-replay \
  --seeds 0,1,2 --workers 3 --db "$DB"
picks 0,1,2 -v unscaled-5step-invert-random-start-gamma-98-noise-floor-crash-replay
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow \
  --seeds 0,1,2 --workers 3 --db "$DB"
picks 0,1,2 -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow
unnamed_drives latest run199:crash-memory-follow-s0 run200:crash-memory-follow-s1 run201:crash-memory-follow-s2
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow \
  --seeds 3,4,5 --workers 3 --db "$DB"
picks 0,1,2,3,4,5 -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow
unnamed_drives latest run202:crash-memory-follow-s3 run203:crash-memory-follow-s4 run204:crash-memory-follow-s5
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow \
  --seeds 6,7 --workers 2 --db "$DB"
picks 0,1,2,3,4,5,6,7 -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow
unnamed_drives latest run205:crash-memory-follow-s6 run206:crash-memory-follow-s7
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise \
  --seeds 0,1,2 --workers 3 --db "$DB"
picks 0,1,2 -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise
unnamed_drives latest run207:brake-noise-follow-s0 run208:brake-noise-follow-s1 run209:brake-noise-follow-s2
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise \
  --seeds 3,4,5 --workers 3 --db "$DB"
picks 0,1,2,3,4,5 -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise
unnamed_drives latest run210:brake-noise-follow-s3 run211:brake-noise-follow-s4 run212:brake-noise-follow-s5
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise \
  --seeds 6,7 --workers 2 --db "$DB"
picks 0,1,2,3,4,5,6,7 -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise
unnamed_drives latest run216:brake-noise-follow-s6 run217:brake-noise-follow-s7
torcs-lab run beyond --variant unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise-centre-band \
  --seeds 0,1,2 --workers 3 --db "$DB"
picks 0,1,2 -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise-centre-band
torcs-lab export-agent run214 --checkpoint latest --db "$DB" -o results/beyond/centre-band-s1.agent.pt
torcs-lab lap --agent results/beyond/centre-band-s1.agent.pt --track g-track-1 --vs berniw \
  --db "$DB" -o results/beyond/lap-centre-band-s1-g-track-1.png
# 2026-12-25: the brake recipe's ablation, each row beside the recipe on its own machine (a
# seed diverges with the CPU): on an AMD EPYC Zen 5 (family 26 model 2) runs 218-226, the
# recipe trained again there under its short name (runs 221-223); on a Zen 3 (family 25
# model 1) runs 227-235, beside the recipe's Zen 3 runs 207-209
for v in brake-recipe-no-crash-memory brake-recipe brake-recipe-no-random-start \
         brake-recipe-no-noise-floor brake-recipe-gamma-99 brake-recipe-no-inverting-gradients; do
  torcs-lab run beyond --variant "$v" --seeds 0,1,2 --workers 3 --db "$DB"
  picks 0,1,2 -v "$v"
done
torcs-lab report --experiment beyond --steps 300000 -v brake-recipe \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow \
  -v brake-recipe-no-crash-memory -v brake-recipe-no-random-start -v brake-recipe-no-noise-floor \
  -v brake-recipe-gamma-99 -v brake-recipe-no-inverting-gradients --name beyond-brake-ablation \
  --db "$DB" --out-dir results/beyond
# the row without the steering and throttle floors, seeds 3-5 (runs 236-238, Zen 3)
torcs-lab run beyond --variant brake-recipe-no-noise-floor --seeds 3,4,5 --workers 3 --db "$DB"
picks 0,1,2,3,4,5 -v brake-recipe-no-noise-floor \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise
# the lap-time goal on the brake recipe (2026-12-25 afternoon, Zen 3, beside runs 207-209):
# a lap of its fastest seed against berniw; discount 0.98 (runs 239-241), the steering limit
# (242-244), zero-mean brake exploration (245-247, cancelled at 76,000-88,000 steps with
# `torcs-lab cancel`: two seeds had never lapped), a steering cost (248-250); and the
# recipe's eight agents driven with 0.1 taken off their brake (its training noise's mean)
torcs-lab lap --agent results/beyond/brake-noise-follow-s2.agent.pt --track g-track-1 --vs berniw \
  --db "$DB" -o results/beyond/lap-brake-noise-follow-s2-g-track-1.png
for v in brake-recipe-gamma-98 brake-recipe-steer-limit brake-recipe-brake-mu-0 \
         brake-recipe-steer-cost; do
  torcs-lab run beyond --variant "$v" --seeds 0,1,2 --workers 3 --db "$DB"
  picks 0,1,2 -v "$v"
done
torcs-lab report --experiment beyond --steps 300000 --seeds 0,1,2 \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise \
  -v brake-recipe-gamma-98 -v brake-recipe-steer-limit -v brake-recipe-steer-cost \
  --name beyond-lap-time --db "$DB" --out-dir results/beyond
for s in 0 1 2 3 4 5 6 7; do
  for offset in -0.1 0.0; do
    python tools/drive_brake_offset.py "results/beyond/brake-noise-follow-s$s.agent.pt" \
      g-track-1,forza,aalborg,alpine-1,wheel-1,g-track-2,e-track-3,ruudskogen,street-1 \
      --offset "$offset"
  done
done > results/beyond/brake-noise-follow-brake-offset.jsonl
torcs-lab report --experiment beyond --steps 300000 \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise-centre-band \
  --name beyond-brake-exploration --db "$DB" --out-dir results/beyond
torcs-lab lap --agent results/beyond/crash-memory-follow-s0.agent.pt --track g-track-1 --vs berniw \
  --db "$DB" -o results/beyond/lap-crash-memory-follow-s0-g-track-1.png
torcs-lab lap --agent results/beyond/brake-noise-follow-s0.agent.pt --track g-track-1 --vs berniw \
  --db "$DB" -o results/beyond/lap-brake-noise-follow-s0-g-track-1.png
torcs-lab report --experiment beyond --steps 300000 \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay \
  -v unscaled-5step-invert-random-start-gamma-985-crash-replay \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow \
  --name beyond-crash-memory --db "$DB" --out-dir results/beyond
CANDIDATES="-v unscaled-5step-invert -v unscaled-5step-invert-half-centre
  -v unscaled-5step-invert-noisy-sensors -v unscaled-5step-invert-lr-decay
  -v unscaled-5step-invert-mirrored"
# shellcheck disable=SC2086
torcs-lab scorecard beyond --steps 300000 $CANDIDATES --db "$DB"
# shellcheck disable=SC2086
torcs-lab scorecard beyond --steps 300000 $CANDIDATES --pick train-best --db "$DB"
torcs-lab baseline --driver berniw,inferno --laps 2 --db "$DB" \
  --tracks g-track-1,forza,aalborg,alpine-1,wheel-1,g-track-2,e-track-3,ruudskogen,street-1
torcs-lab report --experiment beyond --db "$DB" --out-dir results/beyond
torcs-lab scorecard beyond --db "$DB"
torcs-lab scorecard beyond --pick train-best --db "$DB"
ABLATION="-v unscaled-5step-invert -v unscaled-5step -v unscaled-invert -v scaled-5step-invert
  -v unscaled-5step-invert-no-early-end -v unscaled-5step-invert-50hz -v paper"
# shellcheck disable=SC2086
torcs-lab report --experiment beyond --steps 300000 $ABLATION --name beyond-ablation --db "$DB" \
  --out-dir results/beyond
# shellcheck disable=SC2086
torcs-lab scorecard beyond --steps 300000 $ABLATION --db "$DB"
# shellcheck disable=SC2086
torcs-lab scorecard beyond --steps 300000 $ABLATION --pick train-best --db "$DB"
# each run's final agent as a small file; the run names are those of the committed
# database (a fresh database numbers them as this script runs them)
for spec in run1:recipe-s0 run5:recipe-s1 run7:recipe-s2 run4:td3-s0 run6:brake-noise-s0 \
            run3:crash-cost-s0 run8:no-reward-scale-s0 run11:one-pedal-lift-s0 \
            run12:one-pedal-lift-s1 run13:no-reward-scale-s1 run14:no-low-rate-s0 \
            run21:one-pedal-lift-s2; do
  torcs-lab export-agent "${spec%%:*}" --checkpoint latest --db "$DB" \
    -o "results/beyond/${spec##*:}.agent.pt"
done
# runs 15 on (trained with the eval-best checkpoint): the agent at the evaluation that
# drove the training tracks best, as `scorecard --pick train-best` scores it
for spec in run16:one-pedal-demo-s0 run22:unscaled-one-pedal-s2 run24:no-early-end-s1 \
            run25:unscaled-one-pedal-300k-s2 run33:unscaled-one-pedal-300k-s0 \
            run34:unscaled-one-pedal-300k-s1 run43:unscaled-one-pedal-steer-limit-s0; do
  torcs-lab export-agent "${spec%%:*}" --checkpoint eval-best --db "$DB" \
    -o "results/beyond/${spec##*:}.agent.pt"
done
# the 5-step rows' and the steering limit's final agents
for spec in run45:unscaled-one-pedal-steer-limit-s2 run49:unscaled-one-pedal-5step-s0 \
            run50:unscaled-one-pedal-5step-s1 run51:unscaled-one-pedal-5step-s2 \
            run55:unscaled-5step-s0 run56:unscaled-5step-s1 run57:unscaled-5step-s2 \
            run63:unscaled-5step-s3 run64:unscaled-5step-s4; do
  torcs-lab export-agent "${spec%%:*}" --checkpoint latest --db "$DB" \
    -o "results/beyond/${spec##*:}.agent.pt"
done
# the agents on the 11 installed road tracks that no config names ($UNNAMED)
for a in one-pedal-demo-s0 unscaled-one-pedal-s2 unscaled-one-pedal-300k-s2 \
         unscaled-one-pedal-steer-limit-s2 unscaled-one-pedal-5step-s0 unscaled-one-pedal-5step-s1 \
         unscaled-5step-s0 unscaled-5step-s1; do
  torcs-lab drive --agent "results/beyond/$a.agent.pt" --track "$UNNAMED" --json --db "$DB" \
    > "results/beyond/$a-unnamed-road-tracks.jsonl"
done
# the final recipe: each seed's eval-best agent, and its drive on those 11 tracks
unnamed_drives eval-best run73:final-recipe-s0 run74:final-recipe-s1 run75:final-recipe-s2
# the lap time from the learner's side (2026-12-25, runs 251-259)
for v in brake-recipe-batch-64 brake-recipe-3step brake-recipe-actor-lr-3e-4; do
  torcs-lab run beyond --variant "$v" --seeds 0,1,2 --workers 3 --db "$DB"
  picks 0,1,2 -v "$v"
done
torcs-lab report --experiment beyond --steps 300000 --seeds 0,1,2 \
  -v unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-brake-noise \
  -v brake-recipe-batch-64 -v brake-recipe-3step -v brake-recipe-actor-lr-3e-4 \
  --name beyond-learner --db "$DB" --out-dir results/beyond
torcs-lab run beyond --variant brake-recipe-actor-lr-3e-4 --seeds 3,4,5 --workers 3 --db "$DB"
picks 0,1,2,3,4,5 -v brake-recipe-actor-lr-3e-4
