#!/usr/bin/env bash
# The reliability suite: runs one check per row and prints one table; exits non-zero when a row
# fails. Every row is a test that CI runs too (`cargo test`, vitest); `--long` adds the slower
# end-to-end rows. Rows the suite does not have yet are listed as "not built" with the reason
# (see docs/reliability.md); `--strict` counts them as failures.
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
# The Python mcap reader (kill rows) and ONNX Runtime (perception) come from the set-up.
# shellcheck source=/dev/null
source scripts/setup.sh >/dev/null
set +e
long=0
strict=0
for a in "$@"; do
  case "$a" in
    --long) long=1 ;;
    --strict) strict=1 ;;
    *) echo "usage: scripts/reliability.sh [--long] [--strict]" >&2; exit 2 ;;
  esac
done
log="$(mktemp -d)"
rows=()
failed=0

# row NAME EXPECTED COMMAND...: runs COMMAND, records pass/fail, its time and the test count.
row() {
  local name="$1" expect="$2"
  shift 2
  local start end status out="$log/${#rows[@]}.log"
  start=$(date +%s)
  if "$@" >"$out" 2>&1; then status=pass; else status=FAIL; failed=$((failed + 1)); fi
  end=$(date +%s)
  local tests
  tests=$(grep -Eo '[0-9]+ passed' "$out" | awk '{s += $1} END {print s + 0}')
  rows+=("$(printf '| %-44s | %-4s | %5s | %4ss | %s |' "$name" "$status" "$tests" "$((end - start))" "$expect")")
}

missing() {
  rows+=("$(printf '| %-44s | %-4s | %5s | %5s | %s |' "$1" "n/a" "-" "-" "not built: $2")")
  if [[ $strict == 1 ]]; then failed=$((failed + 1)); fi
}

skipped() {
  rows+=("$(printf '| %-44s | %-4s | %5s | %5s | %s |' "$1" "skip" "-" "-" "$2")")
}

lib() { nice -n 5 cargo test -q -p server --lib -- "$@"; }

row "forced takeover (finding 1)" "refused unless silent past the deadman or the terminal code; mission paused" \
  lib pipeline::safety::tests pipeline::services::tests
row "panicking connection task (7)" "the hub still sees Disconnected; no ghost lease" \
  lib sinks::ws::tests
row "end-to-end deadman (4)" "a stalled downlink stops the robot while heartbeats arrive" \
  lib pipeline::safety::tests::a_stalled_downlink_stops_the_robot_while_heartbeats_arrive
row "bounds per request (5)" "listing never reads the live file; limits in the contract" \
  cargo test -q -p protocol
row "HTTP: token, origin, listing (2, 5)" "foreign Origin 403; live file not scanned" \
  lib http::
row "disk below the floor (6)" "recording finished cleanly, reason in /diagnostics, run goes on" \
  lib recording::sink
row "recovery (6)" "every prefix of a recording recovers; unique temp, fsync around rename" \
  lib recording::recover recording::copy
row "console: ?ws= origin, heartbeat echo (2, 4)" "foreign ?ws= ignored; seen_ns echoed" \
  bash -c 'cd web && npx vitest run test/endpoint.test.ts test/client.test.ts'
row "fuzzing: client ops, MCAP recovery" "0 crashes, 0 hangs in ${PROPTEST_CASES:-256/48} cases per property" \
  lib sinks::ws::fuzz recording::recover::tests::any_damaged recording::reader::chunk_tests
row "fuzzing: CSV log, waypoints, scenario TOML" "0 crashes, 0 hangs in ${PROPTEST_CASES:-128/256/64} cases per property, ${FUZZ_CASES:-400} per console format" \
  bash -c 'nice -n 5 cargo test -q -p server --lib -- cli::rhe::fuzz pipeline::waypoints::fuzz && nice -n 5 cargo test -q -p sim --lib -- scenario::fuzz && cd web && npx vitest run test/formats.fuzz.test.ts'
row "fault injection (--fault ...)" "each of the 6 kinds stops, slows or dead-reckons with its reason, then drives on" \
  bash -c 'nice -n 5 cargo test -q -p server --lib -- pipeline::faults pipeline::health && cargo test -q -p e2e --test faults'
row "Dockerfile facts (8)" "trixie base, ORT path, volume, non-root, healthcheck" \
  cargo test -q -p e2e --test dockerfile
if [[ $long == 1 ]]; then
  row "replay needs the lease (3, e2e)" "viewer 403 / playbackControl refused; controller switches" \
    cargo test -q -p e2e --test replay
fi
row "bad network (proxy 300 ms, 5 %, 1 Mbit/s)" "deadman stop within its time + 0.5 s; others' p99 printed" \
  cargo test -q -p e2e --test network -- --nocapture
if [[ $long == 1 ]]; then
  row "kill -9 while recording x20 (6)" "every file recovers, at most 2 s lost each time" \
    env WAYFASTER_KILLS=20 cargo test -q -p e2e --test recording repeated_kill_9_each_recovers -- --nocapture
else
  skipped "kill -9 while recording x20" "runs with --long (one kill runs in CI: e2e --test recording)"
fi
if [[ $long == 1 ]]; then
  # The soak's figures are its `soak:` line.
  row "soak 30 min at --speed 4, 10+1 clients" "RSS growth < 5 % after warm-up, 0 late steps of its own (the machine's printed), no lease left" \
    bash -c 'nice -n 5 cargo build -q --release -p server && WAYFASTER_BIN="$PWD/target/release/wayfaster" WAYFASTER_SOAK_S=${WAYFASTER_SOAK_S:-1800} WAYFASTER_SOAK_SPEED=4 cargo test -q -p e2e --test soak -- --nocapture'
else
  skipped "soak 30 min, 10+1 clients" "runs with --long (40 s at speed 1 in CI: e2e --test soak)"
fi

printf '| %-44s | %-4s | %5s | %5s | %s |\n' "row" "ok" "tests" "time" "what it shows"
printf '|%s|%s|%s|%s|%s|\n' "----------------------------------------------" "------" "-------" "-------" "---"
for r in "${rows[@]}"; do echo "$r"; done
echo
if [[ $failed -gt 0 ]]; then
  echo "$failed row(s) failed; logs in $log" >&2
  exit 1
fi
echo "all rows passed (logs in $log)"
