#!/usr/bin/env bash
# Issue 10's last device work, in one call (about 8 minutes on an H100):
# 1. the flat run to its 100 generations (train_exp.sh; carry runs/flat_issue10 and .whl,
#    unpacked from experiments/results/flat_issue10/run); packs $OUT/flat_issue10.tar.gz;
# 2. then, in the time left, the cost of one physics step of each model variant on this GPU
#    (as is, no leg pairs, no servo friction, the model before issue 10: bench parts=[physics]),
#    with MuJoCo C on every core in the same process; JSON and log in $OUT.
#   BUDGET_S=540 bash experiments/device/issue10_finish.sh
set -uo pipefail
T0=$SECONDS
BUDGET_S=${BUDGET_S:-540}
OUT=${OUT:-/tmp/issue10_finish}
mkdir -p "$OUT"
TRAIN_S=${TRAIN_S:-330}
source experiments/device/setup.sh --require-wheels  # once: the training script inherits it
BUDGET_S=$TRAIN_S OUT=$OUT bash experiments/device/flat_issue10.sh
left=$((BUDGET_S - (SECONDS - T0)))
echo "=== physics (limit ${left}s) at $((SECONDS - T0))s"
timeout "$left" python3 -m mjxgp.bench parts=[physics] physics_worlds="${WORLDS:-[500,4000]}" \
  physics_steps=100 repeats=5 out="$OUT/physics.json" >"$OUT/physics.log" 2>&1
echo "=== physics: rc $? at $((SECONDS - T0))s"
sed -n '/^machine:/,$p' "$OUT/physics.log" | tail -n 30
