# beeflight: `make perch` runs the simulated perching campaign, `make test` runs the tests.
# Both set everything up from nothing (a .venv with pinned packages, a colcon build of ros2_ws).
SHELL := /bin/bash
.DEFAULT_GOAL := help
PYTHON ?= python3
VENV := .venv
VENV_STAMP := $(VENV)/.installed
BUILD_STAMP := ros2_ws/install/.built
# config/ is installed file by file (symlinks): rebuild when files are added or removed (the directories change)
SRC_FILES := $(shell find ros2_ws/src -type f \( -name '*.msg' -o -name '*.srv' -o -name 'CMakeLists.txt' -o -name 'package.xml' -o -name 'setup.cfg' -o -name 'setup.py' -o -path '*/resource/*' \) 2>/dev/null) config config/graphs

.PHONY: help setup build test test-fast perch bench clean

help:
	@echo "make perch   - simulated perching campaign through the node graph (./bee perch)"
	@echo "make test    - the test suite"
	@echo "make test-fast - the in-process cores only (-m \"not graph and not process\")"
	@echo "make setup   - only create .venv and build ros2_ws"
	@echo "make bench   - print the benchmarks' figures"

$(VENV_STAMP): requirements.txt
	@test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --disable-pip-version-check -r requirements.txt
	@touch $@

$(BUILD_STAMP): $(VENV_STAMP) $(SRC_FILES)
	@source tools/env.sh && cd ros2_ws && mkdir -p log && \
	  colcon --log-base log build --symlink-install \
	    --cmake-args -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$$VIRTUAL_ENV/bin/python" > log/last_build.txt 2>&1 \
	  || { cat log/last_build.txt; exit 1; }
	@source tools/env.sh && python -m bee_common.jit > ros2_ws/log/jit_warm_up.txt 2>&1 || { cat ros2_ws/log/jit_warm_up.txt; exit 1; }
	@touch $@

setup build: $(BUILD_STAMP)

test: $(BUILD_STAMP)
	@source tools/env.sh && python -m pytest tests

# the fast lane: tests that start no process (tests/conftest.py fails an unmarked test that does); `make test`
# runs them and the two other lanes, graph (node processes over DDS) and process (./bee end to end, installed
# executables, a second interpreter)
test-fast: $(BUILD_STAMP)
	@source tools/env.sh && python -m pytest tests -m "not graph and not process" -q

perch: $(BUILD_STAMP)
	@./bee perch

bench: $(BUILD_STAMP)
	@source tools/env.sh && for b in bench/bench_*.py; do echo "== $$b"; python $$b || exit 1; done

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log
