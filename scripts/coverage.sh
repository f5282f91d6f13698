#!/usr/bin/env bash
# Line coverage of the safety-critical files by the tests that exercise
# them: the lib's unit tests, tests/live_loop.rs and tests/small (with the
# `drivetune` processes they start). Only our crate is instrumented
# (through RUSTC_WORKSPACE_WRAPPER), so the dependencies are not rebuilt:
# the coverage target directory starts as hard links to the normal one's
# dependencies (no copy, no rebuild), and only our crate's targets are
# compiled there (~10 min on 2 cores), away from the normal build.
# Needs llvm-profdata and llvm-cov of rustc's LLVM major version
# (`rustc -vV`; Debian: `apt-get install llvm-22`).
#   scripts/coverage.sh [FILE...]   (default: the safety layer, the CAN integrity code, the live loop)
set -euo pipefail
cd "$(dirname "$0")/.."
llvm=$(rustc -vV | sed -n 's/^LLVM version: \([0-9]*\).*/\1/p')
profdata=$(command -v "llvm-profdata-$llvm" || command -v llvm-profdata || true)
cov=$(command -v "llvm-cov-$llvm" || command -v llvm-cov || true)
if [ -z "$profdata" ] || [ -z "$cov" ]; then
  echo "coverage needs llvm-profdata and llvm-cov $llvm: apt-get install llvm-$llvm" >&2
  exit 1
fi
files=("$@")
[ ${#files[@]} -eq 0 ] && files=(src/vehicle/safety.rs src/can/integrity.rs src/vehicle/live.rs src/vehicle/realtime.rs)
normal=${CARGO_TARGET_DIR:-target}
export CARGO_TARGET_DIR=${COVERAGE_TARGET_DIR:-$normal-coverage}
if [ ! -d "$CARGO_TARGET_DIR/release" ] && [ -d "$normal/release" ]; then
  mkdir -p "$CARGO_TARGET_DIR"
  cp -al "$normal/release" "$CARGO_TARGET_DIR/"
  # Our crates' artifacts are rebuilt instrumented; a hard link to them
  # would let the instrumented build write through into the normal one.
  (cd "$CARGO_TARGET_DIR/release" && rm -rf .fingerprint/drivetune* incremental/drivetune* \
    deps/*drivetune* build/drivetune* drivetune drivetune-whisper ./*.d libdrivetune*)
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# The wrapper's path is part of cargo's fingerprint: a stable one, so that a
# second run rebuilds nothing.
wrap="$CARGO_TARGET_DIR/coverage-rustc-wrapper"
mkdir -p "$CARGO_TARGET_DIR"
cat >"$wrap" <<'SH'
#!/usr/bin/env bash
rustc="$1"; shift
for a in "$@"; do
  if [ "$a" = drivetune ]; then exec "$rustc" "$@" -Cinstrument-coverage; fi
done
exec "$rustc" "$@"
SH
chmod +x "$wrap"
export RUSTC_WORKSPACE_WRAPPER="$wrap"
bins=$(cargo test --release -p drivetune --lib --test live_loop --test small --no-run 2>&1 |
  sed -n 's/.*Executable [^(]*(\(.*\))/\1/p')
export LLVM_PROFILE_FILE="$work/%p-%m.profraw"
objects=()
for b in $bins; do
  if ! "$b" -q >"$work/$(basename "$b").out" 2>&1; then
    echo "(tests of $(basename "$b") failed, coverage counts what ran:" >&2
    grep -E "^    [a-z_:]+$|panicked at" "$work/$(basename "$b").out" >&2 || true
    echo ")" >&2
  fi
  objects+=(-object "$b")
done
objects+=(-object "$CARGO_TARGET_DIR/release/drivetune")
"$profdata" merge -sparse "$work"/*.profraw -o "$work/all.profdata"
"$cov" report "${objects[@]:1}" -instr-profile="$work/all.profdata" "${files[@]}"
echo "lines never run:"
"$cov" show "${objects[@]:1}" -instr-profile="$work/all.profdata" "${files[@]}" |
  awk '/^\/.*:$/ { file = $0 } /^ *[0-9]+\| *0\|/ { print file, $0 }' | head -80 || true
