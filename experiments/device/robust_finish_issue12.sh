#!/usr/bin/env bash
# Issue 12's comparison after its device call, on the CPU box: what robust_compare_issue12.sh
# leaves undone there (TRANSFER_NEED_S=100000 keeps the MuJoCo C transfers off the GPU time).
#   EXP=updown bash experiments/device/robust_finish_issue12.sh [<the call's files_at folder>]
# 1. unpacks that folder's robust_issue12_$EXP.tar.gz into runs/ and takes its train_*.log;
# 2. takes each committed transfer_<name>.json from experiments/results/robust_issue12_$EXP/,
#    and runs the missing ones (JAX on the CPU; about 16 min each on the 2-core box);
# 3. writes summary.txt and comparison.png (robust_compare_table.py);
# 4. reports each run that has no report (video_mjx=false: the MuJoCo C accurate videos, the
#    ones experiments/results keeps; about 10 min each), its MP4 links replaced by a note,
#    since experiments/results/.gitignore keeps MP4s out;
# 5. copies each run folder (its newest checkpoint, no tb/, logs gzipped by
#    mjxgp.runfolder.compress_logs) with its report, and the logs, transfers, table and figure
#    into experiments/results/robust_issue12_$EXP/, for a commit.
# Each step is skipped where its output exists, so a cut run is started again as it was.
# DIR (the working folder, runs/robust_issue12_$EXP), RES and NAMES (paper k8) can be set for
# a dry run.
set -euo pipefail
EXP=${EXP:-updown}
PY=${PY:-.venv/bin/python}
read -r -a NAMES <<<"${NAMES:-paper k8}"
DIR=${DIR:-runs/robust_issue12_$EXP}
RES=${RES:-experiments/results/robust_issue12_$EXP}
if [ -n "${1:-}" ]; then
  archive=$1/robust_issue12_$EXP.tar.gz
  [ -f "$archive" ] || { echo "$archive: not found" >&2; exit 2; }
  bad=$(tar tzf "$archive" | grep -v "^robust_issue12_$EXP/" || true)
  [ -z "$bad" ] || { echo "$archive: holds more than robust_issue12_$EXP/" >&2; exit 2; }
  mkdir -p "$DIR" && tar xzf "$archive" -C "$DIR" --strip-components=1
  for log in "$1"/train_*.log; do [ ! -f "$log" ] || cp "$log" "$DIR"/; done
fi
for name in "${NAMES[@]}"; do  # a run cut short goes back to the device first
  grep -qs '"finished": *true' "$DIR/$name/summary.json" \
    || { echo "$DIR/$name: not a finished run (its summary.json)" >&2; exit 2; }
done
mkdir -p "$RES"

for name in "${NAMES[@]}"; do
  json=$DIR/transfer_$name.json
  [ -f "$json" ] || [ ! -f "$RES/transfer_$name.json" ] || cp "$RES/transfer_$name.json" "$json"
  [ -f "$json" ] && continue
  echo "=== transfer $name"
  JAX_PLATFORMS=cpu "$PY" -m mjxgp.bench parts=[transfer] scenario="$EXP" \
    population_from="$DIR/$name/best.jsonl" population="${G:-20}" horizon_s=0 out="$json" \
    2>&1 | tee "$DIR/transfer_$name.log"
done

table=$("$PY" experiments/device/robust_compare_table.py "$DIR" "${NAMES[@]}" \
  --figure "$DIR/comparison.png")
echo "$table"
grep -v '^figure: ' <<<"$table" >"$DIR/summary.txt"  # the table alone, as committed

NOTE='MP4 not committed (experiments/results/.gitignore; `python -m mjxgp.report` renders it)'
for name in "${NAMES[@]}"; do
  report=$DIR/$name/report
  if [ ! -f "$report/report.md" ] && [ ! -f "$RES/$name/report/report.md" ]; then
    echo "=== report $name"
    JAX_PLATFORMS=cpu "$PY" -m mjxgp.report "$DIR/$name" video_mjx=false
  fi
  [ ! -f "$report/report.md" ] || sed -E -i "s#: \[MP4\]\(video/[^)]+\.mp4\)#: $NOTE#" "$report/report.md"
done

for name in "${NAMES[@]}"; do
  src=$DIR/$name dest=$RES/$name
  newest=$(find "$src/checkpoints" -mindepth 1 -maxdepth 1 -type d -printf '%f\n' | sort -n | tail -n 1)
  mkdir -p "$dest/checkpoints"
  cp "$src/config.json" "$src/summary.json" "$dest"/
  for log in best.jsonl metrics.jsonl; do [ ! -f "$src/$log" ] || cp "$src/$log" "$dest"/; done
  [ -d "$dest/checkpoints/$newest" ] || cp -r "$src/checkpoints/$newest" "$dest/checkpoints/"
  if [ ! -d "$dest/report" ] && [ -d "$src/report" ]; then
    cp -r "$src/report" "$dest/report" && find "$dest/report" -name '*.mp4' -delete
  fi
  for f in transfer_$name.json transfer_$name.log train_$name.log; do
    [ ! -f "$DIR/$f" ] || cp "$DIR/$f" "$RES"/
  done
done
"$PY" -c 'import sys; from mjxgp.runfolder import compress_logs
for folder in sys.argv[1:]: compress_logs(folder)' "${NAMES[@]/#/$RES/}"
cp "$DIR/summary.txt" "$DIR/comparison.png" "$RES"/
echo "=== done: $RES (bash experiments/device/carry_size.sh .whl before the next device call)"
