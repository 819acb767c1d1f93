#!/usr/bin/env bash
# One device call of a full-size evolution that spans many calls:
#   NAME=flat_issue11 bash experiments/device/train_exp.sh exp=flat [more train settings]
# starts `python -m mjxgp.train <settings> out=runs/$NAME`, or resumes runs/$NAME when it was
# carried in (the settings are then the run's own, from its config.json), stops cleanly before
# BUDGET_S with a checkpoint (exit 75 = resume me), and packs the run folder into
# $OUT/$NAME.tar.gz. Call again, carrying runs/$NAME and .whl, after unpacking that archive
# into runs/, until it prints "finished".
# The compiled generation is kept too (setup.sh's pack_jax_cache): unpack $OUT/jaxcache.tar.gz
# here and carry .jaxcache as well, and a call on the same card skips the compile.
set -uo pipefail
: "${NAME:?set NAME to the run folder under runs/}"
source experiments/device/setup.sh --require-wheels
device_card
RUN=runs/$NAME
BUDGET_S=${BUDGET_S:-480}
if [ -f "$RUN/config.json" ]; then
  python3 -m mjxgp.train resume=$RUN budget_s=$BUDGET_S jax_cache_dir=.jaxcache
else
  python3 -m mjxgp.train "$@" out=$RUN budget_s=$BUDGET_S jax_cache_dir=.jaxcache
fi
rc=$?
# One archive: $OUT drops folders nested as deep as the orbax checkpoints.
tar czf "$OUT/$NAME.tar.gz" -C runs "$NAME"
pack_jax_cache
case $rc in 0) echo "finished";; 75) echo "budget reached: call again";; *) echo "failed: $rc";; esac
