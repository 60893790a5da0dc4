# The commands the README names. Each target does the set-up it needs first.
SHELL := /bin/bash
CARGO ?= cargo
THUMB := thumbv7em-none-eabihf

.PHONY: setup run run-quick reproduce test lint check-cuda firmware firmware-test firmware-bench firmware-check bench fuzz fuzz-ci fmt

# Idempotent: checks each piece and installs only what is missing.
setup:
	@rustup target list --installed | grep -qx $(THUMB) || rustup target add $(THUMB)
	@rustup component list --installed 2>/dev/null | grep -q '^clippy' || rustup component add clippy rustfmt
	@# Debian packages: QEMU for the Cortex-M4F tests, gcc for the C-ABI test, g++ for
	@# libFuzzer (the fuzz targets), a font for the plots.
	@missing=""; command -v qemu-system-arm >/dev/null || missing="$$missing qemu-system-arm"; \
	command -v gcc >/dev/null || missing="$$missing gcc"; \
	command -v g++ >/dev/null || missing="$$missing g++"; \
	test -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf || missing="$$missing fonts-dejavu-core"; \
	if [ -n "$$missing" ]; then \
		if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
		else sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; fi; \
	fi
	@# MuJoCo 3.17.0, the kitchen assets, Mesa EGL, Python protobuf (into .deps/ and the system).
	@./scripts/setup-sim.sh
	@# cantools: the CAN test decodes the project's candump logs with it and fixtures/can/vrb_cia402.dbc.
	@# (Debian's PEP 668 Python refuses plain pip installs: retry with --break-system-packages.)
	@python3 -c "import cantools" 2>/dev/null || python3 -m pip install -q "cantools==45.1.0" \
		|| python3 -m pip install -q --break-system-packages "cantools==45.1.0"

# The main job: the end-to-end demo on the default small data
# (scripts/demo.sh): synthesize 30 egocentric human videos of the other
# world, extract affordance labels and score them against the videos'
# ground truth, check they share nothing with the kitchen, train the tiny
# network, quantize it to int8 (its held-out label error), then measure its
# contacts against the handles' true regions in the MuJoCo kitchen beside
# the committed model's and random contacts'; then the int8 engine's speed
# and one single-shot microwave run with the committed model. Everything
# lands in out/. `make run-quick` measures the committed model only;
# `make reproduce` runs every paradigm at the paper's counts (hours).
TINY_DIR := fixtures/models/tiny
run: setup
	$(CARGO) build --release -p vrb-host
	./scripts/demo.sh
	./target/release/vrb-host bench infer --weights $(TINY_DIR)/model.safetensors --blob $(TINY_DIR)/model.vrbq
	./target/release/vrb-host run --model $(TINY_DIR)/model.vrbq --travel-from $(TINY_DIR) --task kettle --attempts 3

run-quick: setup
	$(CARGO) build --release -p vrb-host
	./scripts/demo.sh --quick

reproduce: setup
	$(CARGO) build --release -p vrb-host
	./scripts/demo.sh --reproduce

# Every test: unit, property, blob, integration (the host driving the real
# firmware under QEMU), CLI; then the Cortex-M4F builds, the firmware
# self-test and kernel check under QEMU, and a C program on the C ABI.
test: setup
	$(CARGO) test --workspace --no-run -q
	$(MAKE) firmware
	$(CARGO) test --workspace
	$(MAKE) firmware-test

# The firmware and its inputs: the committed trained tiny blob plus the host
# engine's output digest for a demo crop (what the self-test compares), the
# firmware binaries for thumbv7em, and the C-ABI library for host and thumb.
FW_DIR := $(CURDIR)/target/firmware
TINY_MODEL := $(CURDIR)/$(TINY_DIR)/model.vrbq
FW_BLOB := $(FW_DIR)/tiny.vrbq
FW_EXPECT := $(FW_DIR)/tiny.expect
FW_ENV := VRB_BLOB=$(FW_BLOB) VRB_EXPECT=$(FW_EXPECT)
HOST_TRIPLE := $(shell rustc -vV | sed -n 's/^host: //p')
firmware: setup
	mkdir -p $(FW_DIR)
	@# The test build's binary: `cargo run` would resolve features without the
	@# dev-dependencies and rebuild burn.
	@test -x ./target/debug/vrb-host || $(CARGO) test --workspace --no-run -q
	@# Copied only when it differs, so an unchanged model does not rebuild the firmware.
	cmp -s $(TINY_MODEL) $(FW_BLOB) || cp $(TINY_MODEL) $(FW_BLOB)
	./target/debug/vrb-host expect --blob $(FW_BLOB) --out $(FW_EXPECT)
	$(CARGO) build -p vrb-core --target $(THUMB) --release
	$(CARGO) build -p vrb-core --target $(THUMB) --release --features dsp
	cd firmware-shim && $(FW_ENV) $(CARGO) build --release --bins
	cd firmware-shim && $(CARGO) build --release -p vrb-capi
	cd firmware-shim && $(CARGO) build --release -p vrb-capi --target $(HOST_TRIPLE)

# Under QEMU: the self-test scenario and the kernel check (each exits with
# its verdict), then a C program linked against the C-ABI library.
firmware-test: firmware
	cd firmware-shim && $(FW_ENV) timeout 600 $(CARGO) run --release --bin selftest
	cd firmware-shim && $(FW_ENV) timeout 600 $(CARGO) run --release --bin kernel_check
	gcc -std=c11 -Wall -Wextra -Werror -O2 -Ifirmware-shim/capi/include \
		firmware-shim/capi/tests/control_step.c \
		firmware-shim/target/$(HOST_TRIPLE)/release/libvrb_capi.a -lm -o $(FW_DIR)/control_step
	$(FW_DIR)/control_step

# Instructions per control cycle and per inference (QEMU -icount shift=0), flash, RAM.
firmware-bench: firmware
	./target/debug/vrb-host firmware bench
	./target/debug/vrb-host firmware bench --json

# Backwards-compatible name for the kernel check alone.
firmware-check: firmware
	cd firmware-shim && $(FW_ENV) timeout 600 $(CARGO) run --release --bin kernel_check

lint: setup
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	$(CARGO) clippy -p vrb-core --target $(THUMB) --features dsp -- -D warnings
	cd firmware-shim && $(CARGO) fmt --all -- --check && $(FW_ENV) $(CARGO) clippy --release --workspace -- -D warnings
	cd firmware-shim && $(CARGO) clippy --release -p vrb-capi --target $(HOST_TRIPLE) -- -D warnings

# The CUDA training path, type-checked (kept out of `lint` for CI time):
# DOCS_RS=1 makes cubecl-llvm's build script skip its LLVM download (no
# internet here; nothing is linked by a check).
check-cuda: setup
	DOCS_RS=1 $(CARGO) check -p vrb-model --features cuda

bench: setup
	$(CARGO) build --release -p vrb-host
	./target/release/vrb-host bench infer --config paper --json
	./target/release/vrb-host bench infer --config tiny --json
	./target/release/vrb-host bench control --json
	./target/release/vrb-host bench sim-speed --json

fmt:
	$(CARGO) fmt --all

# Every fuzz target (blob loader and executor, wire decoder, 100DOH pickle,
# the firmware's receive path with its controller, candump lines, the CAN
# frame decoders) for FUZZ_SECONDS each, from the committed seeds
# (scripts/fuzz.sh; stable cargo, no cargo-fuzz needed). `fuzz-ci`, which
# .ci/run calls, runs each for CI_FUZZ_SECONDS with the quicker build profile.
FUZZ_SECONDS ?= 60
CI_FUZZ_SECONDS := 6
fuzz: setup
	FUZZ_SECONDS=$(FUZZ_SECONDS) ./scripts/fuzz.sh

fuzz-ci: setup
	FUZZ_PROFILE=fuzz-ci FUZZ_SECONDS=$(CI_FUZZ_SECONDS) ./scripts/fuzz.sh
