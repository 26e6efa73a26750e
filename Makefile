# vMDM: `make test` and `make demo` work on a fresh Debian 12 machine (as root).
BUILD ?= build
JOBS ?= $(shell nproc)
PYTHON := /usr/bin/python3
export PYTHONPATH := $(CURDIR)/$(BUILD)/python:$(CURDIR)/addon
# The tests' CLI and module come from the same build (make test BUILD=build-torch2: the LibTorch 2.x one).
export VMDM_BUILD := $(CURDIR)/$(BUILD)
# LibTorch's OpenMP pool and OpenBLAS's pthread pool must not fight over the cores (SPEC §8).
export OMP_WAIT_POLICY ?= PASSIVE
# ccache hits across clones in other folders (CI builds a fresh clone).
export CCACHE_BASEDIR ?= $(CURDIR)

.PHONY: all deps configure build bpy cuda-build extension test test-cpp test-python test-sanitize fuzz fuzz-build fuzz-smoke bench demo clean

all: build

deps:
	@sh scripts/install_deps.sh

$(BUILD)/CMakeCache.txt:
	@$(MAKE) --no-print-directory deps
	cmake -S . -B $(BUILD) -DCMAKE_BUILD_TYPE=Release -DPython3_EXECUTABLE=$(PYTHON) \
	    -DCMAKE_CXX_COMPILER_LAUNCHER=ccache >/dev/null

configure: $(BUILD)/CMakeCache.txt

build: deps configure
	cmake --build $(BUILD) -j $(JOBS)

# PyPI's bpy (Blender 4.5 LTS and 5.0 as Python modules) in .cache/venv-bpy-*, for the add-on tests
# (scripts/setup_bpy.sh: ~1 min each the first time, instant after). Without PyPI the tests skip
# those Blenders and say why.
BPY_SERIES ?= 4.5 5.0
bpy:
	@for s in $(BPY_SERIES); do sh scripts/setup_bpy.sh $$s >/dev/null || \
	    echo "bpy $$s not installed: its add-on tests will be skipped"; done

# The GPU path compiled and linked in every test run, so it cannot rot (issue 28): vmdm and vmdm-core
# against PyPI's CUDA LibTorch 2.x in $(TORCH2_BUILD) (scripts/setup_torch.sh: ~1.2 GB of wheels the
# first time, kept in .cache/; the machine's CUDA toolkit, /usr/local/cuda). That is every
# translation unit of the CLI and the core library, `--device cuda` and the NCCL process group
# included; tests/python/test_cuda_build.py then checks what a machine without a GPU can (device
# selection, the refusals, NCCL's selection logic). Without PyPI it says so and is skipped.
TORCH2_BUILD ?= build-torch2
cuda-build: deps
	@start=$$(date +%s); \
	if ! command -v nvcc >/dev/null && [ ! -x /usr/local/cuda/bin/nvcc ]; then \
	    echo "cuda-build: SKIPPED: no CUDA toolkit (nvcc) on this machine"; exit 0; fi; \
	if ! td=$$(sh scripts/setup_torch.sh); then echo "cuda-build: SKIPPED: PyPI's torch could not be installed (above)"; exit 0; fi; \
	cmake -S . -B $(TORCH2_BUILD) -DCMAKE_BUILD_TYPE=Release -DTorch_DIR="$$td" -DPython3_EXECUTABLE=$(PYTHON) \
	    -DCMAKE_CXX_COMPILER_LAUNCHER=ccache > .cache/cuda-build-configure.log 2>&1 || { tail -20 .cache/cuda-build-configure.log; exit 1; }; \
	grep -E "^-- vmdm: (LibTorch|distributed)" .cache/cuda-build-configure.log; \
	cmake --build $(TORCH2_BUILD) -j $(JOBS) --target vmdm && \
	echo "cuda-build: $$($(TORCH2_BUILD)/bin/vmdm --version) compiled and linked in $$(( $$(date +%s) - start )) s"

# The Blender 4.2+ extension for linux-x64: out/extension/vmdm_blender-VERSION-linux_x64.zip, the add-on
# with vmdm, its shared libraries (LibTorch's included, RPATH $ORIGIN) and the default model inside,
# made by Blender's own builder from the bpy 5.0 wheel and checked by its validator
# (scripts/build_extension.py; README "Blender add-on", "Extension"). About a minute.
EXTENSION_OUT ?= out/extension
extension: build
	@sh scripts/setup_bpy.sh 5.0 >/dev/null
	$(PYTHON) scripts/build_extension.py --build $(BUILD) --out $(EXTENSION_OUT)

test: build bpy cuda-build
	cd $(BUILD) && ctest --output-on-failure -j $(JOBS) --timeout 900
	@$(MAKE) --no-print-directory fuzz-smoke
	$(PYTHON) -m pytest -q tests/python

# The C++ tests and the CLI tests (pytest driving build-sanitize/bin/vmdm) under ASan + UBSan.
# Not part of `make test`: a second full build, ~3x slower tests. Reports go to stderr and fail the run.
SAN_BUILD ?= build-sanitize
SAN_ENV := ASAN_OPTIONS=detect_leaks=1:abort_on_error=0:halt_on_error=1:strict_string_checks=1 \
    UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 LSAN_OPTIONS=suppressions=$(CURDIR)/cmake/lsan.supp
test-sanitize: build
	cmake -S . -B $(SAN_BUILD) -DCMAKE_BUILD_TYPE=RelWithDebInfo -DVMDM_SANITIZE=ON -DPython3_EXECUTABLE=$(PYTHON) \
	    -DCMAKE_CXX_COMPILER_LAUNCHER=ccache >/dev/null
	cmake --build $(SAN_BUILD) -j $(JOBS) --target vmdm vmdm_tests
	cd $(SAN_BUILD) && $(SAN_ENV) ctest --output-on-failure -j $(JOBS) --timeout 1800
	$(SAN_ENV) VMDM_CLI=$(CURDIR)/$(SAN_BUILD)/bin/vmdm $(PYTHON) -m pytest -q tests/python/test_cli_prepare.py \
	    tests/python/test_eval_cli.py tests/python/test_training_kill.py

# libFuzzer targets of the file parsers and of `vmdm serve`'s request parser (cpp/fuzz,
# docs/fuzzing.md): clang, ASan + UBSan, no LibTorch.
# Each run starts from the committed seeds (cpp/fuzz/corpus/<target>) and keeps what it finds in
# $(FUZZ_BUILD)/corpus/<target>; a crash, hang (> 10 s), leak or > 2 GB of memory fails the run and
# leaves the input in $(FUZZ_BUILD)/artifacts/. `make fuzz` runs each target FUZZ_SECONDS; `make
# fuzz-smoke` (part of `make test`) FUZZ_SMOKE_SECONDS.
FUZZ_BUILD ?= build-fuzz
FUZZ_SECONDS ?= 600
FUZZ_SMOKE_SECONDS ?= 15
FUZZ_TARGETS := bvh asf_amc npz retarget_preset model_meta serve_protocol
FUZZ_RUN = mkdir -p $(FUZZ_BUILD)/corpus/$$t $(FUZZ_BUILD)/artifacts $(FUZZ_BUILD)/logs && \
    $(FUZZ_BUILD)/fuzz_$$t $(FUZZ_BUILD)/corpus/$$t cpp/fuzz/corpus/$$t -rss_limit_mb=2048 -timeout=10 \
    -print_final_stats=1 -artifact_prefix=$(FUZZ_BUILD)/artifacts/$$t-
fuzz-build: deps
	cmake -S cpp/fuzz -B $(FUZZ_BUILD) -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_BUILD_TYPE=RelWithDebInfo \
	    -DCMAKE_CXX_COMPILER_LAUNCHER=ccache >/dev/null
	cmake --build $(FUZZ_BUILD) -j $(JOBS)
fuzz: fuzz-build
	@for t in $(FUZZ_TARGETS); do echo "fuzz_$$t: $(FUZZ_SECONDS) s"; \
	    $(FUZZ_RUN) -max_total_time=$(FUZZ_SECONDS) 2>&1 | tee $(FUZZ_BUILD)/logs/$$t.log | grep -E "^(stat::|Done)|ERROR"; \
	    grep -q "^Done" $(FUZZ_BUILD)/logs/$$t.log || { tail -40 $(FUZZ_BUILD)/logs/$$t.log; exit 1; }; done
fuzz-smoke: fuzz-build
	@for t in $(FUZZ_TARGETS); do \
	    $(FUZZ_RUN) -max_total_time=$(FUZZ_SMOKE_SECONDS) > $(FUZZ_BUILD)/logs/$$t.smoke.log 2>&1 && \
	    grep -q "^Done" $(FUZZ_BUILD)/logs/$$t.smoke.log || { tail -40 $(FUZZ_BUILD)/logs/$$t.smoke.log; exit 1; }; \
	    echo "fuzz_$$t: $$(grep '^Done' $(FUZZ_BUILD)/logs/$$t.smoke.log), no crash"; done

bench: build
	$(BUILD)/bin/bench_geometry

# Under xvfb-run when it is there, so Workbench gets an OpenGL context even where EGL has none.
demo: build
	$$(command -v xvfb-run >/dev/null && echo xvfb-run -a) blender -b --factory-startup -noaudio --python-exit-code 1 \
	    --python scripts/demo.py -- --model models/default.pt --out out

clean:
	rm -rf $(BUILD)
