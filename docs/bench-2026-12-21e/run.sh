#!/bin/bash
# issue 10 on the quiet machine (AMD EPYC family 25 model 17, Zen 4): bench update x3 at one
# thread + 2 threads, then end to end alternated with the pre-#10 code x4, then one call
# with 2 runs in parallel. /work/base is `git archive 3c891be` (the code before issue 10)
# with its own robot built into /work/base-cache (make -C torcs_lab/torcs/robot
# INCLUDE=.../headers/include OUT=/work/base-cache/robot; python -m torcs_lab.torcs.install overlay)
set -u
out=/work/main/docs/bench-2026-12-21e
mkdir -p $out
lscpu > $out/lscpu.txt
for i in 1 2 3; do
  (cd /work/main && .venv/bin/torcs-lab bench update --threads 1 --json > $out/update-t1-$i.json 2>/dev/null)
done
(cd /work/main && .venv/bin/torcs-lab bench update --threads 2 --json > $out/update-t2-1.json 2>/dev/null)
for i in 1 2 3 4; do
  (cd /work/base && TORCS_LAB_CACHE=/work/base-cache PYTHONPATH=/work/base /work/main/.venv/bin/python -c "from torcs_lab.cli import main; main()" bench train --runs 1 --repeats 1 --json > $out/e2e-before-$i.json 2>$out/e2e-before-$i.err)
  (cd /work/main && .venv/bin/torcs-lab bench train --runs 1 --repeats 1 --json > $out/e2e-after-$i.json 2>/dev/null)
done
(cd /work/main && .venv/bin/torcs-lab bench train --runs 2 --repeats 1 --json > $out/e2e-after-runs2.json 2>/dev/null)
echo done
