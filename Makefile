# One entry point for people and CI. Every target bootstraps .venv from the pinned
# requirements first, so a fresh clone needs nothing but python3 and make.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PACKAGES := sim_node policies afford_nodes ros2_ws/src/afford_bringup
SETUPS := $(addsuffix /setup.py,$(PACKAGES))

# DDS on one host: keep discovery on this machine.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export RMW_IMPLEMENTATION ?= rmw_fastrtps_cpp

.PHONY: venv demo test bench bench-ros bench-env clean

venv: $(STAMP)

$(STAMP): requirements.txt $(SETUPS)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps --config-settings editable_mode=compat $(addprefix -e ,$(PACKAGES))
	touch $@

demo: $(STAMP)
	$(BIN)/afford team ros2_ws/demo.yaml

test: $(STAMP)
	$(BIN)/python -m pytest -q tests

bench-ros: $(STAMP)
	$(BIN)/afford bench ros

# The peers of `afford bench env` (VMAS, mpe2) are benchmark-only: requirements-bench.txt.
bench-env: $(STAMP)
	$(BIN)/python -m pip install --quiet -r requirements-bench.txt
	$(BIN)/afford bench env

bench: bench-ros bench-env

clean:
	rm -rf $(VENV) .pytest_cache
