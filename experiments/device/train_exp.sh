#!/usr/bin/env bash
# One device call of full-size evolutions that span many calls:
#   NAME=flat_issue11 bash experiments/device/train_exp.sh exp=flat [more train settings]
# starts `python -m mjxgp.train <settings> out=runs/$NAME`, or resumes runs/$NAME when it was
# carried in (the settings are then the run's own, from its config.json), stops cleanly before
# BUDGET_S with a checkpoint (exit 75 = resume me), and packs the run folder into
# $OUT/$NAME.tar.gz. Call again, carrying runs/$NAME and .whl, after unpacking that archive
# into runs/, until it prints "finished".
# A queue, so that a run finishing early in a call hands the rest of the call to the next:
#   QUEUE="slope_up_issue11 slope_down_issue11 updown_issue11:exp=updown" bash .../train_exp.sh
# Each entry is NAME or NAME:SETTINGS (joined by commas; used only to start a new run). They run
# in order, each with what is left of BUDGET_S, the next only after one has finished, and none
# with under MIN_S (default 60) seconds left, and none new (no run folder yet) with under
# MIN_NEW_S (default 240): generation 0 holds the compile and the redraws and cannot stop
# early (108 and 150 s for exp=flat and exp=updown on an H200, 2026-12-24), so a new run started
# late overruns the call and returns nothing. Every run that ran is packed. A finished run
# resumed only says so, so a queue may be called again as it is.
# A NAME without settings whose folder is not there yet is started with the settings that
# $RUNS_FILE (default experiments/device/runs.txt: one NAME:SETTINGS a line) gives it, so a
# campaign's queue need only name its runs; a name found nowhere is an error.
# The compiled generation is kept too (setup.sh's pack_jax_cache): unpack $OUT/jaxcache.tar.gz
# here and carry .jaxcache as well, and a call on the same card skips the compile.
set -uo pipefail
T0=$SECONDS
source experiments/device/setup.sh --require-wheels
device_card
BUDGET_S=${BUDGET_S:-480}
MIN_S=${MIN_S:-60}
MIN_NEW_S=${MIN_NEW_S:-240}
if [ -z "${QUEUE:-}" ]; then
  : "${NAME:?set NAME to the run folder under runs/, or QUEUE to several}"
  QUEUE=$NAME
  EXTRA=("$@")
else
  EXTRA=()
fi
mkdir -p runs
rc=0
for entry in $QUEUE; do
  name=${entry%%:*}
  left=$((BUDGET_S - (SECONDS - T0)))
  if [ "$left" -lt "$MIN_S" ]; then echo "=== $name: not started (${left}s left)"; rc=75; break; fi
  run=runs/$name
  if [ ! -f "$run/config.json" ] && [ "$left" -lt "$MIN_NEW_S" ]; then
    echo "=== $name: not started (${left}s left; a new run needs MIN_NEW_S=${MIN_NEW_S}s)"
    rc=75; break
  fi
  echo "=== $name at $((SECONDS - T0))s, budget ${left}s"
  if [ -f "$run/config.json" ]; then
    python3 -m mjxgp.train resume=$run budget_s=$left jax_cache_dir=.jaxcache
  else
    settings=("${EXTRA[@]}")
    if [ "$entry" = "$name" ] && [ ${#settings[@]} = 0 ]; then
      entry=$(grep -m1 "^$name:" "${RUNS_FILE:-experiments/device/runs.txt}" 2>/dev/null)
      if [ -z "$entry" ]; then
        echo "=== $name: no runs/$name to resume and no settings to start it"; rc=2; break
      fi
    fi
    [ "$entry" != "$name" ] && IFS=, read -r -a settings <<<"${entry#*:}"
    python3 -m mjxgp.train "${settings[@]}" out=$run budget_s=$left jax_cache_dir=.jaxcache
  fi
  rc=$?
  # One archive per run: $OUT drops folders nested as deep as the orbax checkpoints.
  [ -d "$run" ] && tar czf "$OUT/$name.tar.gz" -C runs "$name"
  case $rc in 0) echo "=== $name: finished";; 75) echo "=== $name: budget reached: call again";;
    *) echo "=== $name: failed: $rc";; esac
  [ "$rc" = 0 ] || break
done
pack_jax_cache
case $rc in 0) echo "finished";; 75) echo "budget reached: call again";; *) echo "failed: $rc";; esac
exit $rc
