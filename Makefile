# piezo_force_control: two commands for a newcomer (see README.md)
#   make demo   the simulated gripper through the paper's experiments
#   make test   the whole default test suite
#   make test-fast  the in-process tests only (no node processes, no end-to-end suites)
# Both set themselves up on first use: .venv (pinned PyPI packages) and the colcon build.

# The first of these that really runs and is 3.11 or 3.12 (the ROS 2 wheels' versions).
PYTHON_BOOT ?= $(shell for p in python3.11 python3.12 python3; do \
    $$p -c 'import sys; sys.exit(sys.version_info[:2] not in ((3, 11), (3, 12)))' 2>/dev/null \
    && { command -v $$p; break; }; done)
VENV        := .venv
PY          := $(VENV)/bin/python
STAMP       := $(VENV)/.installed
BUILD_STAMP := install/.built
OUT         ?= demo_out
PYTEST_ARGS ?=
# tiny matrices: BLAS threads only cost (see piezo_force_control/__init__.py)
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: setup build demo test test-fast test-all bench clean distclean

setup: $(STAMP) $(BUILD_STAMP) $(VENV)/bin/piezo-force

$(STAMP): requirements.txt requirements-dev.txt constraints.txt
	@echo "[setup] creating $(VENV) with $(PYTHON_BOOT)"
	@test -n "$(PYTHON_BOOT)" || { echo "setup: needs Python 3.11 or 3.12 (the ROS 2 Jazzy wheels)"; exit 2; }
	@test -x $(PY) || $(PYTHON_BOOT) -m venv $(VENV)
	@env -u _ROS_WHEELS_BOOTSTRAP_COMPLETE $(PY) -m pip install --quiet --disable-pip-version-check -r requirements-dev.txt -c constraints.txt
	@touch $@

# colcon build (the ros2 run layout: install/piezo_force_control/lib/piezo_force_control/<exe>).
# --symlink-install: source edits take effect without a rebuild.
$(BUILD_STAMP): $(STAMP) setup.py setup.cfg package.xml $(wildcard config/*.yaml) $(wildcard launch/*.py)
	@echo "[setup] colcon build"
	@env -u _ROS_WHEELS_BOOTSTRAP_COMPLETE PATH="$(CURDIR)/$(VENV)/bin:$$PATH" \
	    $(VENV)/bin/colcon build --symlink-install --build-base build --install-base install \
	    --event-handlers console_stderr- > /dev/null
	@touch $@

build: $(BUILD_STAMP)

# The piezo-force command on the venv's PATH: the colcon environment, then the CLI.
$(VENV)/bin/piezo-force: Makefile $(STAMP)
	@printf '%s\n' '#!/usr/bin/env bash' \
	  '# piezo-force, written by make setup: the CLI inside this checkout'"'"'s colcon environment.' \
	  'unset _ROS_WHEELS_BOOTSTRAP_COMPLETE' \
	  'AMENT_TRACE_SETUP_FILES= COLCON_TRACE= . "$(CURDIR)/install/setup.sh"' \
	  'exec "$(CURDIR)/$(VENV)/bin/python" -m piezo_force_control.cli "$$@"' > $@
	@chmod +x $@

demo: setup
	@$(VENV)/bin/piezo-force demo --out $(OUT)

# pytest inside the colcon environment, so node tests find the executables as ros2 run does.
RUN_IN_ENV := unset _ROS_WHEELS_BOOTSTRAP_COMPLETE; AMENT_TRACE_SETUP_FILES= COLCON_TRACE= . ./install/setup.sh;

test: setup
	@$(RUN_IN_ENV) $(PY) -m pytest $(PYTEST_ARGS)

# while working: no node processes (ros), no identify/diagnose end to end (heavy)
test-fast: setup
	@$(RUN_IN_ENV) $(PY) -m pytest -m 'not ros and not heavy' $(PYTEST_ARGS)

test-all: setup
	@$(RUN_IN_ENV) $(PY) -m pytest --run-slow $(PYTEST_ARGS)

bench: setup
	@$(VENV)/bin/piezo-force bench --out bench/results.json

clean:
	rm -rf build install log demo_out

distclean: clean
	rm -rf $(VENV)
