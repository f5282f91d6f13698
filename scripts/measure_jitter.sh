#!/usr/bin/env bash
# The live loop's period error against the wall clock, plain and real-time
# mode, in one run under one load: the simulated car in its own process over
# UDP (`sim vehicle --real-time`), `drive` pacing by the wall clock, and
# LOAD busy processes beside them (default 2: both cores of this machine
# kept busy, as an on-board language model would). Prints one JSON line per
# mode with the jitter (p50/p99/max ms, overruns), the skipped periods and
# the trip's metrics. Needs `cargo build --release` first (the binary is
# looked for in $CARGO_TARGET_DIR, else target/).
#   scripts/measure_jitter.sh [SCENARIO] [LOAD]
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${CARGO_TARGET_DIR:-target}/release/drivetune
scenario=${1:-lane_change}
load=${2:-2}
data=$(mktemp -d)
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; rm -rf "$data"; }
trap cleanup EXIT
for _ in $(seq 1 "$load"); do
  (while :; do :; done) &
  pids+=($!)
done
for mode in plain realtime; do
  flags=()
  [ "$mode" = realtime ] && flags=(--realtime)
  coproc SIM { "$bin" --data-dir "$data" sim vehicle --can udp-listen:127.0.0.1:0 \
    --scenario "$scenario" --seed 42 --real-time 2>&1 >"$data/$mode.sim.json"; }
  read -r first <&"${SIM[0]}"
  addr=${first#*udp-listen:}
  addr=${addr%% *}
  out=$("$bin" --data-dir "$data" drive --can "udp:$addr" --scenario "$scenario" \
    --json --log "$data/$mode.log" "${flags[@]}")
  wait "$SIM_PID" 2>/dev/null || true
  python3 - "$mode" "$out" "$data/$mode.sim.json" <<'PY'
import json, sys
r = json.loads(sys.argv[2])
try:
    m = json.loads(open(sys.argv[3]).read().strip().splitlines()[-1]).get("metrics")
except (OSError, IndexError, ValueError):
    m = None
keep = ["max_lateral_error", "mean_abs_ax", "mean_abs_jx", "mean_abs_ay", "mean_abs_jy", "min_ttc", "trip_time", "end"]
print(json.dumps({"mode": sys.argv[1], "end": r["end"], "jitter": r["jitter"],
                  "missed_periods": r["missed_periods"], "compute_p99_ms": r["compute_p99_ms"],
                  "realtime": r["realtime"],
                  "metrics": {k: v for k, v in (m or {}).items() if k in keep}}))
PY
done
