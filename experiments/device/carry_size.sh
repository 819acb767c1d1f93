#!/usr/bin/env bash
# Before a device call: the bytes it would carry, against the device tool's limit of 64 MiB
# for tracked files, untracked files that git does not ignore, and the carried paths.
#   bash experiments/device/carry_size.sh .whl .jaxcache runs/slope_down_issue11
# Prints each part and the room left; exit 1 when over (the call would be refused: drop
# .jaxcache first, it only saves a compile). Every committed result makes every call larger.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
LIMIT=$((64 * 1024 * 1024))
bytes() { xargs -0 -r du -cb -- 2>/dev/null | awk '$2 == "total" {s += $1} END {print s + 0}'; }
mib() { awk -v b="$1" 'BEGIN {printf "%.1f", b / 1048576}'; }
tracked=$(git ls-files -z | bytes)
untracked=$(git ls-files -z --others --exclude-standard | bytes)
total=$((tracked + untracked))
printf '%-40s %8s MiB\n' "tracked files" "$(mib "$tracked")"
printf '%-40s %8s MiB\n' "untracked, not ignored" "$(mib "$untracked")"
for p in "$@"; do
  if [ -e "$p" ]; then
    b=$(du -sb -- "$p" | cut -f1)
    total=$((total + b))
    printf '%-40s %8s MiB\n' "$p" "$(mib "$b")"
  else
    printf '%-40s %12s\n' "$p" "absent"
  fi
done
left=$((LIMIT - total))
printf '%-40s %8s MiB of 64 (%s MiB left)\n' "total" "$(mib "$total")" \
  "$(mib "$left")"
[ "$left" -ge 0 ] || { echo "over the 64 MiB a call may carry: the call would be refused"; exit 1; }
