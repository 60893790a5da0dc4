#!/usr/bin/env bash
# Runs every fuzz target for FUZZ_SECONDS (default 60) on its corpus, seeded
# from the committed seeds (fuzz/seeds/TARGET) and the committed fixtures
# (the tiny blob, the 100DOH pickles); prints each target's executions and
# fails on the first crash.
#
# Built with plain stable cargo and the instrumentation flags cargo-fuzz
# passes with `--sanitizer none` (stable ships no ASan runtime; the targets
# look for panics, overflows and out-of-limit torques, which need none), so
# neither nightly nor cargo-fuzz has to be installed. FUZZ_PROFILE=fuzz-ci
# (what .ci/run uses) builds the dependencies outside the parsers unoptimised
# to save CI minutes; the default is release.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${FUZZ_SECONDS:-60}
profile=${FUZZ_PROFILE:-release}
triple=$(rustc -vV | sed -n 's/^host: //p')
targets=(blob_load blob_fixed_crc wire_decoder epic_pickle firmware_poll candump_line can_frames)
for t in "${targets[@]}"; do
    mkdir -p "fuzz/corpus/$t" "fuzz/artifacts/$t"
    if [ -d "fuzz/seeds/$t" ]; then cp -n fuzz/seeds/"$t"/* "fuzz/corpus/$t/"; fi
done
cp fixtures/models/tiny/model.vrbq fuzz/corpus/blob_load/tiny.vrbq
cp fixtures/models/tiny/model.vrbq fuzz/corpus/blob_fixed_crc/tiny.vrbq
cp fixtures/human-videos/hand-objects/P01/*.pkl fuzz/corpus/epic_pickle/
cd fuzz
flags=(-Cpasses=sancov-module
    -Cllvm-args=-sanitizer-coverage-level=4
    -Cllvm-args=-sanitizer-coverage-inline-8bit-counters
    -Cllvm-args=-sanitizer-coverage-pc-table
    -Cllvm-args=-sanitizer-coverage-trace-compares
    --cfg fuzzing -Cdebug-assertions -Coverflow-checks)
# --target keeps the flags off build scripts and proc macros.
RUSTFLAGS="${flags[*]}" cargo build -q --profile "$profile" --target "$triple" --bins
bin="target/$triple/$profile"
total=0
for t in "${targets[@]}"; do
    log=$(mktemp)
    start=$(date +%s)
    if ! "$bin/$t" "corpus/$t" -artifact_prefix="artifacts/$t/" \
        -max_total_time="$secs" -rss_limit_mb=2048 >"$log" 2>&1; then
        tail -40 "$log"
        echo "fuzz: $t FAILED (artifact under fuzz/artifacts/$t)" >&2
        exit 1
    fi
    runs=$(grep -o 'Done [0-9]* runs' "$log" | tail -1 | grep -o '[0-9]*')
    echo "fuzz: $t: ${runs:-?} executions in $(($(date +%s) - start)) s"
    total=$((total + ${runs:-0}))
    rm -f "$log"
done
echo "fuzz: ${#targets[@]} targets, $total executions, no crash"
