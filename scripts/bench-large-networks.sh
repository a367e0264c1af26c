#!/usr/bin/env bash
# Start-up on large networks: `host networks` (parse, import, generate the 11 groups, inspect
# the network in SUMO, route or check every pair) on netgenerate grids with a light at every
# junction, beside bare `sumo` loading the same network, with the host's peak resident memory
# (GNU time). Usage: scripts/bench-large-networks.sh
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
eval "$("$root/scripts/setup.sh" 2>/dev/null)"
host="$root/target/release/host"
dir="${DRMARL_CACHE:-$HOME/.cache/drmarl}/bench-large-networks"
mkdir -p "$dir"
TIMEFORMAT=%R
printf '%-8s %7s %8s %10s %12s %7s %14s\n' net lights pairs "sumo (s)" "host (s)" ratio "host peak (MB)"
for n in 8 12 20; do
  net="$dir/grid$n.net.xml"
  [ -f "$net" ] || netgenerate --grid --grid.number "$n" --grid.attach-length 150 -j traffic_light \
    --no-warnings true -o "$net" >/dev/null
  s=$( { time sumo -n "$net" --end 1 --no-step-log true >/dev/null 2>&1; } 2>&1 )
  # GNU time: wall seconds and peak resident kB of the host.
  read -r h kb < <(/usr/bin/time -f '%e %M' "$host" networks "$net" 2>&1 >"$dir/grid$n.txt" | tail -1)
  pairs=$(awk '$2 == "N_to_S" {print $3}' "$dir/grid$n.txt")
  printf '%-8s %7d %8s %10s %12s %7.1f %14.0f\n' "grid$n" $((n * n)) "$pairs" "$s" "$h" "$(echo "$h / $s" | bc -l)" \
    "$(echo "$kb / 1024" | bc -l)"
done
