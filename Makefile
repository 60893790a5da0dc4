# The commands the README names. Each target does the set-up it needs first.
SHELL := /bin/bash
CARGO ?= cargo
THUMB := thumbv7em-none-eabihf

.PHONY: setup run test lint check-cuda firmware firmware-test firmware-bench firmware-check bench fuzz fmt

# Idempotent: checks each piece and installs only what is missing.
setup:
	@rustup target list --installed | grep -qx $(THUMB) || rustup target add $(THUMB)
	@rustup component list --installed 2>/dev/null | grep -q '^clippy' || rustup component add clippy rustfmt
	@# Debian packages: QEMU for the Cortex-M4F tests, gcc for the C-ABI test, a font for the plots.
	@missing=""; command -v qemu-system-arm >/dev/null || missing="$$missing qemu-system-arm"; \
	command -v gcc >/dev/null || missing="$$missing gcc"; \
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

# The main job. Today: build a random-weight, calibrated network of each
# configuration, run it with the int8 engine and with burn f32, print what
# both computed and how fast; render the MuJoCo kitchen; synthesize five
# egocentric human videos in the EPIC-KITCHENS layout, extract affordance
# labels from them and score the labels against the videos' ground truth;
# time the committed trained model, draw its prediction on a frame (into
# out/) and let it open the slide cabinet in the simulator.
TINY_DIR := fixtures/models/tiny
run: setup
	$(CARGO) build --release -p vrb-host
	./target/release/vrb-host bench infer --config tiny
	./target/release/vrb-host bench infer --config paper
	mkdir -p out/sim
	./target/release/vrb-host sim render --task microwave --out out/sim/microwave.png --depth out/sim/microwave_depth.png --mask out/sim/microwave_robot.png
	./target/release/vrb-host fixtures human-videos --out out/human-videos --clips 5 --seed 0
	./target/release/vrb-host extract --frames out/human-videos/EPIC-KITCHENS --detections out/human-videos/hand-objects \
		--annotations out/human-videos/annotations/EPIC_100_train.csv --out out/labels
	./target/release/vrb-host extract score --labels out/labels --truth out/human-videos/ground_truth.jsonl
	@# The committed trained tiny model: timed with its weights, run on a frame (overlay in out/infer/).
	./target/release/vrb-host bench infer --weights $(TINY_DIR)/model.safetensors --blob $(TINY_DIR)/model.vrbq
	mkdir -p out/infer
	./target/release/vrb-host infer --model $(TINY_DIR)/model.vrbq --box 100,0,200,200 \
		--image out/human-videos/EPIC-KITCHENS/P01/rgb_frames/P01_01/frame_0000000001.jpg --overlay out/infer/overlay.png
	@# ... and acts on it in the kitchen: look, predict, lift, plan, execute (3 attempts).
	./target/release/vrb-host run --model $(TINY_DIR)/model.vrbq --task slide-cabinet --attempts 3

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

# Fuzz the blob loader (and executor) and the wire decoder for FUZZ_SECONDS per target, seeded with a real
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
	cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run --sanitizer none wire_decoder -- -max_total_time=$(FUZZ_SECONDS) -rss_limit_mb=2048
	mkdir -p fuzz/corpus/epic_pickle && cp fixtures/human-videos/hand-objects/P01/*.pkl fuzz/corpus/epic_pickle/
	cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run --sanitizer none epic_pickle -- -max_total_time=$(FUZZ_SECONDS) -rss_limit_mb=2048
