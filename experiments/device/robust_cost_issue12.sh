#!/usr/bin/env bash
# Issue 12, item 5, in one device call (about 7.5 minutes on an H100): seconds per generation of
# sim.robust at k = 1, 4, 8 and 16 perturbed worlds per individual, population 500, flat, 30 s,
# at today's default sim settings, with the paper's single evaluation (sim.robust off) in the
# same process. What is timed is the whole batched evaluation (a generation less its
# millisecond variation step): `python -m mjxgp.bench parts=[robust_cost]`
# (mjxgp/speedbench.py), every evaluation compiled at once on all cores, called once, then
# timed in turn in each of REPEATS rounds. JSON, log and card go to $OUT; the table is last.
# On an H100 (2026-12-15) lowering and compiling the five took 3.5 to 4.5 minutes and one round
# of calls 53 s, so a call of 330 s was cut before its first timed round: give it BUDGET_S 540.
# A CPU dry run with tiny sizes (checks the commands, not the speed):
#   OUT=/tmp/o12 SMOKE=1 bash experiments/device/robust_cost_issue12.sh
set -uo pipefail
T0=$SECONDS
BUDGET_S=${BUDGET_S:-540}
OUT=${OUT:-/tmp/robust_cost_issue12}
mkdir -p "$OUT"
source experiments/device/setup.sh
PY=${PY:-python3}
device_card | tee "$OUT/card.txt"
if [ "${SMOKE:-0}" = 1 ]; then
  POP=4; H=0.2; KS=${KS:-[1,2]}; REP=1
else
  POP=500; H=30; KS=${KS:-[1,4,8,16]}; REP=${REPEATS:-2}
fi
left=$((BUDGET_S - (SECONDS - T0)))
echo "=== robust_cost: population $POP, flat, ${H} s, k in $KS, $REP repeats (limit ${left}s)"
PYTHONUNBUFFERED=1 timeout "$left" "$PY" -m mjxgp.bench parts=[robust_cost] population=$POP \
  scenario=flat horizon_s=$H robust_ks="$KS" repeats=$REP out="$OUT/robust_cost.json" \
  >"$OUT/robust_cost.log" 2>&1
rc=$?
echo "=== robust_cost: rc $rc at $((SECONDS - T0))s"
if [ "$rc" = 0 ]; then
  sed -n '/^machine:/,$p' "$OUT/robust_cost.log"
else
  tail -n 30 "$OUT/robust_cost.log"  # the rows measured before a timeout are in the log
fi
exit "$rc"
