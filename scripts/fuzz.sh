#!/usr/bin/env bash
# Runs every fuzz target for FUZZ_SECONDS (default 60) on its corpus, seeded
# from the committed seeds (fuzz/seeds/TARGET) and the committed fixtures
# (the tiny blob, the 100DOH pickles); prints each target's executions and
# fails on the first crash. cargo-fuzz needs nightly flags: RUSTC_BOOTSTRAP
# lets the stable toolchain accept them, and the sanitizer is off (stable
# ships no ASan runtime).
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${FUZZ_SECONDS:-60}
targets=(blob_load blob_fixed_crc wire_decoder epic_pickle firmware_poll candump_line can_frames)
for t in "${targets[@]}"; do
    mkdir -p "fuzz/corpus/$t"
    if [ -d "fuzz/seeds/$t" ]; then cp -n fuzz/seeds/"$t"/* "fuzz/corpus/$t/"; fi
done
cp fixtures/models/tiny/model.vrbq fuzz/corpus/blob_load/tiny.vrbq
cp fixtures/models/tiny/model.vrbq fuzz/corpus/blob_fixed_crc/tiny.vrbq
cp fixtures/human-videos/hand-objects/P01/*.pkl fuzz/corpus/epic_pickle/
cd fuzz
export RUSTC_BOOTSTRAP=1
cargo fuzz build --sanitizer none
for t in "${targets[@]}"; do
    log=$(mktemp)
    if ! cargo fuzz run --sanitizer none "$t" "corpus/$t" -- \
        -max_total_time="$secs" -rss_limit_mb=2048 >"$log" 2>&1; then
        tail -40 "$log"
        echo "fuzz: $t FAILED (artifact under fuzz/artifacts/$t)" >&2
        exit 1
    fi
    echo "fuzz: $t: $(grep -o 'Done [0-9]* runs in [0-9]* second(s)' "$log" | tail -1)"
    rm -f "$log"
done
