#!/usr/bin/env bash
# Issue 12, item 4: the paper's single evaluation against sim.robust.k=8, evolved for the same
# G generations (20: flat's two trainings fit one H100 call, 2026-12-23) at full size
# (population 500, one run of controller 1) on $EXP (flat, or
# EXP=updown), then the generation bests of each replayed in MuJoCo C at the accurate
# reference (1 ms, converged Newton) under 8 held-out perturbed worlds and unperturbed
# (`python -m mjxgp.bench parts=[transfer]`, on every CPU core), and a table comparing them
# with the GPU seconds per generation of each (metrics.jsonl, with the card it ran on).
#
# Resumable across device calls: everything lives in $DIR (runs/robust_issue12_$EXP); each
# call does what is left within BUDGET_S (training stops with a checkpoint, a transfer is
# started only with TRANSFER_NEED_S left), packs $DIR into $OUT/robust_issue12_$EXP.tar.gz and
# exits 75 while work is left ("call again"), 0 once the table is complete. To call again,
# unpack the archive into runs/ and $OUT/jaxcache.tar.gz here, and carry
# runs/robust_issue12_$EXP, .jaxcache and .whl. The transfer
# part needs no GPU (JAX_PLATFORMS=cpu): it can also run on any machine with the run folders.
# A CPU dry run with tiny sizes (checks the commands, not the results):
#   OUT=/tmp/o12b SMOKE=1 BUDGET_S=3000 bash experiments/device/robust_compare_issue12.sh
set -uo pipefail
T0=$SECONDS
EXP=${EXP:-flat}
BUDGET_S=${BUDGET_S:-540}
OUT=${OUT:-/tmp/robust_compare_issue12}
DIR=runs/robust_issue12_$EXP
PY=${PY:-python3}
RESERVE_S=20  # packing the archive and the table
mkdir -p "$OUT" "$DIR"
source experiments/device/setup.sh
device_card
if [ "${SMOKE:-0}" = 1 ]; then  # tiny sizes: checks the commands, not the results
  G=${G:-2}; MIN_TRAIN_S=${MIN_TRAIN_S:-60}; TRANSFER_NEED_S=${TRANSFER_NEED_S:-60}
  SIZE=(population=8 n_seeds=4 gp.tournament_size=4 scenario.duration_s=0.2 sim.cpg.ramp_s=0.1)
  TRANSFER=(horizon_s=0.2 transfer.k=2)
else
  G=${G:-20}; MIN_TRAIN_S=${MIN_TRAIN_S:-150}; TRANSFER_NEED_S=${TRANSFER_NEED_S:-240}
  SIZE=()
  TRANSFER=(horizon_s=0)  # the scenario's stages, as evolved
fi
# name -> the settings it differs by (the paper's evaluation is the default)
declare -A EXTRA=([paper]="" [k8]="sim.robust.enabled=true sim.robust.k=8")
NAMES=(paper k8)
left() { echo $((BUDGET_S - RESERVE_S - (SECONDS - T0))); }

finished() {  # finished RUN: its summary.json says the run reached its generations
  "$PY" -c 'import json, pathlib, sys
p = pathlib.Path(sys.argv[1]) / "summary.json"
sys.exit(0 if p.exists() and json.loads(p.read_text()).get("finished") else 1)' "$1"
}

train() {  # train NAME: start or resume runs/.../NAME within the budget; 0 once finished
  local name=$1 run=$DIR/$1 budget rc
  finished "$run" && return 0
  budget=$(left)
  if [ "$budget" -lt "$MIN_TRAIN_S" ]; then echo "=== $name: not started (${budget}s left)"; return 75; fi
  echo "=== train $name (budget_s=$budget) at $((SECONDS - T0))s"
  if [ -f "$run/config.json" ]; then
    args=(resume="$run")
  else  # EXTRA[$name] unquoted: whitespace-separated key=value settings
    args=(exp="$EXP" runs=1 controllers=[1] generations="$G" out="$run" "${SIZE[@]}" ${EXTRA[$name]})
  fi
  # budget_s stops between generations with a checkpoint; timeout (SIGTERM: checkpoint kept,
  # exit 130) only if a first generation outlasts it
  PYTHONUNBUFFERED=1 timeout $((budget + 30)) "$PY" -m mjxgp.train "${args[@]}" \
    budget_s="$budget" jax_cache_dir=.jaxcache 2>&1 | tee -a "$OUT/train_$name.log"
  rc=$?
  echo "=== train $name: rc $rc at $((SECONDS - T0))s"
  case $rc in 0 | 75 | 130 | 124) finished "$run" || return 75 ;; *) return "$rc" ;; esac
}

transfer() {  # transfer NAME: the generation bests of NAME in MuJoCo C, once
  local name=$1 json=$DIR/transfer_$1.json budget rc
  [ -f "$json" ] && return 0
  budget=$(left)
  if [ "$budget" -lt "$TRANSFER_NEED_S" ]; then
    echo "=== transfer $name: not started (${budget}s left)"; return 75
  fi
  echo "=== transfer $name (limit ${budget}s) at $((SECONDS - T0))s"
  JAX_PLATFORMS=cpu PYTHONUNBUFFERED=1 timeout "$budget" "$PY" -m mjxgp.bench \
    parts=[transfer] scenario="$EXP" population_from="$DIR/$name/best.jsonl" population="$G" \
    "${TRANSFER[@]}" out="$json" >"$OUT/transfer_$name.log" 2>&1
  rc=$?
  echo "=== transfer $name: rc $rc at $((SECONDS - T0))s"
  [ "$rc" = 0 ] || tail -n 20 "$OUT/transfer_$name.log"
  [ "$rc" = 124 ] && return 75  # out of time: the next call starts it again
  return "$rc"
}

status=0
note() {  # note RC: 75 (work left) unless something failed, which wins
  if [ "$1" != 0 ] && { [ "$status" = 0 ] || [ "$1" != 75 ]; }; then status=$1; fi
}
for name in "${NAMES[@]}"; do train "$name"; note $?; done
if [ "$status" = 0 ]; then  # both runs finished
  for name in "${NAMES[@]}"; do transfer "$name"; note $?; done
fi
# One archive: $OUT drops folders nested as deep as the orbax checkpoints.
tar czf "$OUT/robust_issue12_$EXP.tar.gz" -C runs "robust_issue12_$EXP"
pack_jax_cache  # carried next time as .jaxcache, it saves the recompiles

echo "=== summary (${SECONDS}s)"
figure=()  # the figure once both transfers are in, straight to $OUT
[ "$status" = 0 ] && figure=(--figure "$OUT/comparison.png")
"$PY" experiments/device/robust_compare_table.py "$DIR" "${NAMES[@]}" "${figure[@]}"
case $status in 0) echo "finished" ;; 75) echo "work left: call again" ;; *) echo "failed: $status" ;; esac
exit "$status"
