# The commands the README names. Each target does the set-up it needs first.
SHELL := /bin/bash
CARGO ?= cargo
THUMB := thumbv7em-none-eabihf

.PHONY: setup run test lint firmware-check bench fuzz fmt

# Idempotent: checks each piece and installs only what is missing.
setup:
	@rustup target list --installed | grep -qx $(THUMB) || rustup target add $(THUMB)
	@rustup component list --installed 2>/dev/null | grep -q '^clippy' || rustup component add clippy rustfmt
	@if ! command -v qemu-system-arm >/dev/null; then \
		if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq qemu-system-arm; \
		else sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq qemu-system-arm; fi; \
	fi

# The main job. Today: build a random-weight, calibrated network of each
# configuration, run it with the int8 engine and with burn f32, print what
# both computed and how fast.
run: setup
	$(CARGO) build --release -p vrb-host
	./target/release/vrb-host bench infer --config tiny
	./target/release/vrb-host bench infer --config paper

# Every test: unit, property, blob, integration, CLI, then the Cortex-M4F
# build and its check under QEMU.
test: setup
	$(CARGO) test --workspace
	$(MAKE) firmware-check

# vrb-core for thumbv7em (with and without the DSP path), then kernel_check
# under QEMU: DSP == scalar on the emulated Cortex-M4, for a tiny model in flash.
FW_BLOB := $(CURDIR)/target/firmware/tiny.vrbq
firmware-check: setup
	$(CARGO) build -p vrb-core --target $(THUMB) --release
	$(CARGO) build -p vrb-core --target $(THUMB) --release --features dsp
	mkdir -p target/firmware
	@# The test build's binary: `cargo run` would resolve features without the
	@# dev-dependencies and rebuild burn.
	$(CARGO) test --workspace --no-run -q
	./target/debug/vrb-host demo-blob --config tiny --out $(FW_BLOB)
	cd firmware-shim && VRB_BLOB=$(FW_BLOB) timeout 600 $(CARGO) run --release --bin kernel_check

lint: setup
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	$(CARGO) clippy -p vrb-core --target $(THUMB) --features dsp -- -D warnings
	cd firmware-shim && $(CARGO) fmt -- --check && VRB_BLOB=$(FW_BLOB) $(CARGO) clippy --release -- -D warnings

bench: setup
	$(CARGO) build --release -p vrb-host
	./target/release/vrb-host bench infer --config paper --json
	./target/release/vrb-host bench infer --config tiny --json

fmt:
	$(CARGO) fmt --all

# Fuzz the blob loader (and executor) for FUZZ_SECONDS per target, seeded with a real
# tiny blob. cargo-fuzz needs nightly flags; RUSTC_BOOTSTRAP lets the stable
# toolchain accept them, and the sanitizer is off (stable ships no ASan runtime).
FUZZ_SECONDS ?= 60
fuzz: setup
	@command -v cargo-fuzz >/dev/null || $(CARGO) install cargo-fuzz --locked
	$(CARGO) build --release -p vrb-host
	mkdir -p fuzz/corpus/blob_load fuzz/corpus/blob_fixed_crc
	./target/release/vrb-host demo-blob --config tiny --out fuzz/corpus/blob_load/tiny.vrbq
	cp fuzz/corpus/blob_load/tiny.vrbq fuzz/corpus/blob_fixed_crc/
	cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run --sanitizer none blob_load -- -max_total_time=$(FUZZ_SECONDS) -rss_limit_mb=2048
	cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run --sanitizer none blob_fixed_crc -- -max_total_time=$(FUZZ_SECONDS) -rss_limit_mb=2048
