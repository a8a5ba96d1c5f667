#!/bin/bash
# Issue 10's measurements in one call, into OUT (docs/bench-<date>/ in practice): lscpu, three
# `bench update --threads 1 --json` and one at 2 threads, PAIRS pairs of `bench train --runs 1
# --repeats 1 --json` alternated with the code before issue 10 (first in each pair), then one
# `bench train --runs 2 --repeats 1 --json`. Run it on a quiet machine (no training beside it:
# the two share the cores) after `make setup`, from the repository root:
#
#   tools/bench-issue10.sh docs/bench-$(date +%F)         # PAIRS=4 by default
#
# The baseline is `git archive $BASE` (3c891be: the Python fused update, lockstep) with its own
# robot built from the same TORCS headers into its own cache, so that neither code's robot or
# overlay replaces the other's. It is built once into $BASE_DIR and reused.
set -euo pipefail
out=${1:?usage: tools/bench-issue10.sh OUT_DIR}
pairs=${PAIRS:-4}
base_rev=${BASE:-3c891be}
root=$(git rev-parse --show-toplevel)
bin=$root/.venv/bin
cache=${TORCS_LAB_CACHE:-$HOME/.cache/torcs-lab}
base_dir=${BASE_DIR:-/tmp/torcs-lab-base-$base_rev}
base_cache=$base_dir-cache

[ -x "$bin/torcs-lab" ] || { echo "no $bin/torcs-lab: run make setup first" >&2; exit 1; }
[ -d "$cache/headers/include" ] || { echo "no TORCS headers in $cache/headers: run make setup" >&2; exit 1; }

if [ ! -f "$base_dir/.built" ]; then
  echo "baseline: $base_rev into $base_dir" >&2
  rm -rf "$base_dir" "$base_cache"
  mkdir -p "$base_dir" "$base_cache"
  git -C "$root" archive "$base_rev" | tar -x -C "$base_dir"
  make -s -C "$base_dir/torcs_lab/torcs/robot" INCLUDE="$cache/headers/include" \
    OUT="$base_cache/robot" PYTHON="$bin/python"
  (cd "$base_dir" && TORCS_LAB_CACHE=$base_cache PYTHONPATH=$base_dir \
    "$bin/python" -m torcs_lab.torcs.install overlay)
  touch "$base_dir/.built"
fi

baseline() {  # the pre-#10 code's CLI, with its own cache (robot, overlay)
  (cd "$base_dir" && TORCS_LAB_CACHE=$base_cache PYTHONPATH=$base_dir \
    "$bin/python" -c "from torcs_lab.cli import main; main()" "$@")
}

mkdir -p "$out"
lscpu > "$out/lscpu.txt"
date -u +%FT%TZ > "$out/started.txt"
for i in 1 2 3; do
  "$bin/torcs-lab" bench update --threads 1 --json > "$out/update-t1-$i.json" 2> "$out/update-t1-$i.err"
done
"$bin/torcs-lab" bench update --threads 2 --json > "$out/update-t2-1.json" 2> "$out/update-t2-1.err"
for i in $(seq 1 "$pairs"); do
  baseline bench train --runs 1 --repeats 1 --json > "$out/e2e-before-$i.json" 2> "$out/e2e-before-$i.err"
  "$bin/torcs-lab" bench train --runs 1 --repeats 1 --json > "$out/e2e-after-$i.json" 2> "$out/e2e-after-$i.err"
done
"$bin/torcs-lab" bench train --runs 2 --repeats 1 --json > "$out/e2e-after-runs2.json" 2> "$out/e2e-after-runs2.err"
date -u +%FT%TZ > "$out/ended.txt"
"$bin/python" "$root/tools/bench_issue10_summary.py" "$out" | tee "$out/summary.txt"
