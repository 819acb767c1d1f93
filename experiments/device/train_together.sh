#!/usr/bin/env bash
# Two full-size evolutions sharing one GPU in one device call, and what sharing buys:
#   RUNS="slope_up_issue11:exp=slope_up slope_down_issue11:exp=slope_down" \
#     BUDGET_S=420 bash experiments/device/train_together.sh
# Each NAME:SETTINGS (settings joined by commas) is one `python -m mjxgp.train` process, as in
# train_exp.sh: it starts runs/NAME or resumes it when carried in, and stops cleanly before
# BUDGET_S with a checkpoint. A GPU step is latency bound below ~1000 worlds, so a second
# process may fill the first one's idle gaps. To measure that in the same call, the first run
# goes alone until its first generation of this call is written, and only then the second
# starts; TIMELINE (seconds, then the generations of each run written so far) is sampled every
# second, and the summary prints each run's seconds per generation alone and together. Each
# process gets 1/N of the GPU memory (JAX takes 75 % by default, which leaves the second none).
# Archives: $OUT/NAME.tar.gz per run (unpack into runs/, then carry runs/NAME again), and the
# compile cache (setup.sh's pack_jax_cache).
# A CPU dry run (checks the commands, not the speed):
#   OUT=/tmp/ot SMOKE=1 BUDGET_S=400 bash experiments/device/train_together.sh
set -uo pipefail
T0=$SECONDS
BUDGET_S=${BUDGET_S:-420}
OUT=${OUT:-/tmp/train_together}
mkdir -p "$OUT" runs
source experiments/device/setup.sh --require-wheels
PY=${PY:-python3}
device_card | tee "$OUT/card.txt"
if [ "${SMOKE:-0}" = 1 ]; then
  RUNS=${RUNS:-"smoke_a:exp=smoke,generations=2 smoke_b:exp=smoke,generations=2"}
fi
read -r -a specs <<<"${RUNS:?set RUNS to NAME:SETTINGS pairs}"
n=${#specs[@]}
export XLA_PYTHON_CLIENT_MEM_FRACTION
XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(round(0.9 / $n, 2))")

generations_written() {  # generations_written NAME: metrics lines (one per run x controller x gen)
  [ -f "runs/$1/metrics.jsonl" ] && wc -l <"runs/$1/metrics.jsonl" || echo 0
}

start() {  # start I: launch run I in the background
  local name=${specs[$1]%%:*} settings=${specs[$1]#*:}
  local left=$((BUDGET_S - (SECONDS - T0) - 15))  # 15 s to pack the archives
  if [ -f "runs/$name/config.json" ]; then
    args=(resume="runs/$name")
  else
    IFS=, read -r -a args <<<"$settings"
    args+=(out="runs/$name")
  fi
  echo "=== $name: ${args[*]} budget_s=$left at $((SECONDS - T0))s"
  PYTHONUNBUFFERED=1 "$PY" -m mjxgp.train "${args[@]}" budget_s=$left jax_cache_dir=.jaxcache \
    >"$OUT/$name.log" 2>&1 &
  pids[$1]=$!
}

names=()
for s in "${specs[@]}"; do names+=("${s%%:*}"); done
first0=$(generations_written "${names[0]}")
start 0
: >"$OUT/timeline.txt"
started=1
while :; do
  line="$((SECONDS - T0))"
  for name in "${names[@]}"; do line+=" $(generations_written "$name")"; done
  echo "$line" >>"$OUT/timeline.txt"
  # the others start once the first has written a generation in this call
  if [ "$started" -lt "$n" ] && [ "$(generations_written "${names[0]}")" -gt "$first0" ]; then
    for ((i = started; i < n; i++)); do start "$i"; done
    started=$n
  fi
  alive=0
  for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive=1; done
  [ "$alive" = 0 ] && break
  sleep 1
done
for ((i = 0; i < started; i++)); do
  wait "${pids[$i]}"
  rc=$?
  tail -n 3 "$OUT/${names[$i]}.log"
  case $rc in 0) v="finished";; 75) v="budget reached: call again";; *) v="failed: $rc";; esac
  echo "=== ${names[$i]}: $v"
  tar czf "$OUT/${names[$i]}.tar.gz" -C runs "${names[$i]}"
done
pack_jax_cache
"$PY" - "$OUT/timeline.txt" "${names[@]}" <<'PYEOF'
# Seconds per generation (training's own figure, metrics.jsonl) of each run, split by the
# timeline into generations written while the first ran alone and while all ran together; the
# generation that straddles a start or an end is left out.
import json, statistics, sys
from pathlib import Path
timeline = [[int(x) for x in ln.split()] for ln in Path(sys.argv[1]).read_text().splitlines()]
names = sys.argv[2:]
lines0 = [timeline[0][1 + i] for i in range(len(names))]
def gens(name, start_lines):  # [(index in this call, seconds)], one per generation
    rows = [json.loads(ln) for ln in Path(f"runs/{name}/metrics.jsonl").read_text().splitlines()]
    per = len({(r["run"], r["controller"]) for r in rows})
    new = rows[start_lines:]
    return per, [(i, r["seconds"]) for i, r in enumerate(new[::per]) if "seconds" in r]
def first_time(i, lines):  # when run i had written `lines` metrics lines
    return next((t[0] for t in timeline if t[1 + i] >= lines), None)
others_t = [first_time(i, lines0[i] + 1) for i in range(1, len(names))]
together_from = max((t for t in others_t if t is not None), default=None)
def split(i, per, g):  # together: began after all had started, ended before any stopped
    alone, both = [], []
    ends = [first_time(i, lines0[i] + per * (k + 1)) for k, _ in g]
    last = min(first_time(j, final) for j, final in enumerate(timeline[-1][1:]))
    for (k, s), end in zip(g, ends):
        if end is None:
            continue
        if together_from is None or end < together_from:
            alone.append(s)
        elif end - s > together_from and end <= last:
            both.append(s)
    return alone, both
med = lambda xs: f"{statistics.median(xs):.2f} s ({len(xs)})" if xs else "none"
print("| run | s per generation alone (generations) | together |")
print("|---|---|---|")
rates = {}
for i, name in enumerate(names):
    per, g = gens(name, lines0[i])
    alone, both = split(i, per, g)
    rates[name] = (alone, both)
    print(f"| {name} | {med(alone)} | {med(both)} |")
a0 = rates[names[0]][0]
if a0 and all(rates[n][1] for n in names):
    r = statistics.median(a0) * sum(1 / statistics.median(rates[n][1]) for n in names)
    print(f"generations per second together over {names[0]} alone: {r:.2f}x"
          " (equal-sized runs: the throughput gained by sharing)")
PYEOF
