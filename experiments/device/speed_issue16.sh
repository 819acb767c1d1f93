#!/usr/bin/env bash
# Issue 16 on one GPU, over two or three device calls (PARTS, below): where a physics step's
# time goes, what each speed lever buys (physics only, 500/4000/16000 worlds, as_is baseline and
# MuJoCo C on every core in the same process), throughput and memory per world at 4k/16k/64k,
# and the GPU fidelity check of the adopted defaults against MuJoCo C at 1 ms. Every part is a
# `python -m mjxgp.bench` part (mjxgp/speedbench.py); its JSON and log go to $OUT, and a short
# table of everything is printed last. Parts run in order of importance (the GPU fidelity check
# comes after the timings: the levers' CPU fidelity verdicts are in BENCHMARKS.md) and are
# skipped when BUDGET_S would be exceeded. PARTS picks a subset (default, in this order:
# levers capsule_feet profile throughput levers_16k fidelity xla_flags; profile_cb only when
# named), so the work can be
# split over short calls: a call that the device pool takes back returns nothing, and a short
# one loses less. More parts are run only when named: finished_worlds (and finished_worlds_4k),
# the cost of stopping finished worlds; offspring, the cost of training's offspring_redraws.
# XLA_PICK="0 2" runs only those of the XLA flag sets (below; 0 is the no-flags baseline), so
# that the two that matter fit one short call beside another part.
# Sizes can be shrunk for a CPU dry run (slow compiles), e.g.
#   OUT=/tmp/o SMOKE=1 LEVERS=[cg] LIMIT_SCALE=10 BUDGET_S=3000 bash experiments/device/speed_issue16.sh
set -uo pipefail
T0=$SECONDS
BUDGET_S=${BUDGET_S:-450}
OUT=${OUT:-/tmp/speed_issue16}
mkdir -p "$OUT"
source experiments/device/setup.sh
PY=${PY:-python3}
device_card
if [ "${SMOKE:-0}" = 1 ]; then  # tiny sizes: checks the commands, not the speed
  W2=[2]; W3=[3]; W23=[2,3]; CW=[2]; TW=[2]; PW=[2]; STEPS=3; POP=2; SEEDS=1; H=0.2; REP=1; OFF_POP=8
  XLA_SETS=(); FW_POP=8; FW_POP_4K=16
else
  W2=[500,4000]; W3=[16000]; W23=[500,4000,16000]; CW=[500,4000]; TW=[4096,16384,65536]; PW=[500,8000]; STEPS=100
  POP=${FID_POP:-54}; SEEDS=10; H=30; REP=3; OFF_POP=500; FW_POP=500; FW_POP_4K=4000
  # the first, no flags, is the same-call baseline (levers may have run in another call)
  XLA_SETS=("" --xla_gpu_enable_command_buffer=
    --xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,WHILE,CONDITIONAL)
fi
LEVERS=${LEVERS:-[fixed_arms,cg,ls3,sensors_once,default]}
DEFAULTS=fixed_arms+ls3+sensors_once  # the defaults before capsule_feet, spelled as levers
PARTS=" ${PARTS:-levers capsule_feet profile throughput levers_16k fidelity xla_flags} "
wanted() { [[ $PARTS == *" $1 "* ]]; }  # wanted PART: PART is one of PARTS
POPULATION=experiments/results/flat_h200_issue10/run

part() {  # part NAME LIMIT_S ESTIMATE_S ARGS...: one bench run, skipped if the budget is short
  local name=$1 limit=$2 need=$3; shift 3
  wanted "${name%_[0-9]}" || return 0  # xla_flags_N is part xla_flags
  local left=$((BUDGET_S - (SECONDS - T0)))
  if [ "$left" -lt "$need" ]; then echo "=== $name: skipped (${left}s left)"; return; fi
  limit=$((limit * ${LIMIT_SCALE:-1}))
  [ "$limit" -gt "$left" ] && limit=$left
  echo "=== $name (limit ${limit}s) at $((SECONDS - T0))s"
  env ${XLA_FLAGS:+XLA_FLAGS="$XLA_FLAGS"} timeout "$limit" "$PY" -m mjxgp.bench "$@" \
    out="$OUT/$name.json" >"$OUT/$name.log" 2>&1
  local rc=$?
  echo "=== $name: rc $rc at $((SECONDS - T0))s"
  if [ "$rc" = 0 ]; then sed -n '/^machine:/,$p' "$OUT/$name.log"; else tail -n 30 "$OUT/$name.log"; fi
}

part levers 200 60 parts=[levers] levers="$LEVERS" lever_worlds="$W2" lever_c_worlds="$CW" \
  physics_steps=$STEPS repeats=$REP
# the contact-set lever (sim.capsule_feet, BENCHMARKS.md, a default since 2026-12-23): the
# defaults with it and with the foot boxes
part capsule_feet 200 100 parts=[levers] levers=[$DEFAULTS,default] \
  lever_worlds="$W23" lever_c_worlds="$CW" physics_steps=$STEPS repeats=$REP
# with XLA's command buffers off: under them (the default) the trace shows each captured graph
# of kernels as one command_buffer_N event that no stage owns (H200, 2026-12-23: 92 % of the
# device time). profile_cb keeps them on, the wall time of the default flags.
XLA_FLAGS=--xla_gpu_enable_command_buffer= part profile 200 130 parts=[profile] levers=[default] \
  profile_worlds="$PW" repeats=$REP
part profile_cb 200 130 parts=[profile] levers=[default] profile_worlds="$PW" repeats=$REP
part throughput 200 130 parts=[throughput] levers=[default] throughput_worlds="$TW" \
  physics_steps=$((STEPS / 2 + 1)) repeats=$REP
# with MuJoCo C at 16000 worlds too: the throughput table's same-call C row (as_is and default)
part levers_16k 230 130 parts=[levers] levers="$LEVERS" lever_worlds="$W3" lever_c_worlds="$W3" \
  physics_steps=$STEPS repeats=$REP
part fidelity 240 150 parts=[lever_fidelity] levers=[default] population_from=$POPULATION \
  population=$POP prepend_seeds=$SEEDS horizon_s=$H
# On an H200 (2026-12-17) the limits of 90 s (profile, throughput) and 50 s (each XLA run)
# cut every part before its first figure: compiling as_is and the default at each size takes
# longer. Profile and throughput now print each row as it is measured.
# XLA options for a latency-bound loop, each its own process (flags are read at start-up);
# compared with xla_flags_0, the default lever without flags, in the same call
i=-1
for flags in "${XLA_SETS[@]}"; do
  i=$((i + 1))
  [[ " ${XLA_PICK:-${!XLA_SETS[*]}} " == *" $i "* ]] || continue
  wanted xla_flags && echo "XLA_FLAGS=$flags"
  XLA_FLAGS=$flags part "xla_flags_$i" 110 90 parts=[levers] levers=[default] lever_worlds="$W2" \
    lever_c_worlds=[] physics_steps=$STEPS repeats=$REP
done

# Not in the default PARTS: stopping finished worlds (sim.compact_levels, BENCHMARKS.md
# "Finished worlds"), the whole evaluation of a random population (gen 0: about half falls)
# at two batch sizes, off and 2 levels compiled together.
part finished_worlds 300 200 parts=[finished_worlds] population=$FW_POP horizon_s=$H \
  compact_levels_timed=[2] repeats=$REP
part finished_worlds_4k 300 200 parts=[finished_worlds] population=$FW_POP_4K horizon_s=$H \
  compact_levels_timed=[2] repeats=$REP

# not issue 16's, and not in the default PARTS: the GPU cost of one offspring_redraws round
# (BENCHMARKS.md, "Feasible offspring"), on the flat run's newest checkpoint (generation 100;
# the CPU figures used its generation 69)
part offspring 150 90 parts=[variation,offspring] offspring_rounds=[0,1,4] \
  population_from=experiments/results/flat_issue10/run population=$OFF_POP horizon_s=$H \
  repeats=$REP

echo "=== summary (${SECONDS}s)"
"$PY" - "$OUT" <<'PYEOF'
import json, sys
from pathlib import Path
from mjxgp import bench, speedbench
for f in sorted(Path(sys.argv[1]).glob("*.json")):
    res = json.loads(f.read_text())
    m = res["machine"]
    flags = m.get("xla_flags", "")
    print(f"--- {f.stem}: {m['jax_device']}, {m['cpu']} ({m['cores']} cores), JAX {m['jax']}"
          + (f", XLA_FLAGS={flags}" if flags else ""))
    # issue 16's tables; the whole bench table for a part of another issue
    print("\n".join(speedbench.tables(res) or bench.table(res).splitlines()))
PYEOF
