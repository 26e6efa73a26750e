# vMDM: `make test` and `make demo` work on a fresh Debian 12 machine (as root).
BUILD ?= build
JOBS ?= $(shell nproc)
PYTHON := /usr/bin/python3
export PYTHONPATH := $(CURDIR)/$(BUILD)/python:$(CURDIR)/addon
# LibTorch's OpenMP pool and OpenBLAS's pthread pool must not fight over the cores (SPEC §8).
export OMP_WAIT_POLICY ?= PASSIVE
# ccache hits across clones in other folders (CI builds a fresh clone).
export CCACHE_BASEDIR ?= $(CURDIR)

.PHONY: all deps configure build test test-cpp test-python bench demo clean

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

test: build
	cd $(BUILD) && ctest --output-on-failure -j $(JOBS) --timeout 900
	$(PYTHON) -m pytest -q tests/python

bench: build
	$(BUILD)/bin/bench_geometry

# Under xvfb-run when it is there, so Workbench gets an OpenGL context even where EGL has none.
demo: build
	$$(command -v xvfb-run >/dev/null && echo xvfb-run -a) blender -b --factory-startup -noaudio --python-exit-code 1 \
	    --python scripts/demo.py -- --model models/default.pt --out out

clean:
	rm -rf $(BUILD)
