#!/usr/bin/env bash
# One device call of the issue-10 flat run (exp=flat runs=1 controllers=[1], population 500, at
# the model's validated settings): starts it, or resumes runs/flat_issue10 when it was carried in,
# stops cleanly before BUDGET_S with a checkpoint (exit 75 = resume me), and packs the run folder
# into $OUT as flat_issue10.tar.gz. Call it again, carrying runs/flat_issue10 and .whl, until it prints "finished".
set -uo pipefail
source experiments/device/setup.sh --require-wheels
device_card
RUN=runs/flat_issue10
BUDGET_S=${BUDGET_S:-500}
if [ -f "$RUN/config.json" ]; then
  python3 -m mjxgp.train resume=$RUN budget_s=$BUDGET_S jax_cache_dir=.jaxcache
else
  python3 -m mjxgp.train exp=flat runs=1 controllers=[1] out=$RUN budget_s=$BUDGET_S \
    jax_cache_dir=.jaxcache
fi
rc=$?
# One archive: $OUT drops folders nested as deep as the orbax checkpoints.
tar czf "$OUT/flat_issue10.tar.gz" -C runs flat_issue10
case $rc in 0) echo "finished";; 75) echo "budget reached: call again";; *) echo "failed: $rc";; esac
