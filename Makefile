# One entry point for people and CI. Every target bootstraps .venv from the pinned
# requirements first, so a fresh clone needs nothing but python3 and make.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEV_STAMP := $(VENV)/.dev-installed
PACKAGES := sim_node policies afford_nodes ros2_ws/src/afford_bringup
SETUPS := $(addsuffix /setup.py,$(PACKAGES))

# DDS on one host: keep discovery on this machine.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export RMW_IMPLEMENTATION ?= rmw_fastrtps_cpp

.PHONY: venv demo test lint colcon faults study bench bench-ros bench-env bench-scale bench-train bench-planners clean

venv: $(STAMP)

# `source .venv/bin/activate` also keeps DDS discovery on this machine, as the targets here
# do (a shell that sets ROS_AUTOMATIC_DISCOVERY_RANGE or RMW_IMPLEMENTATION itself keeps it).
ACTIVATE_DDS := export ROS_AUTOMATIC_DISCOVERY_RANGE="$${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}" RMW_IMPLEMENTATION="$${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"

$(STAMP): requirements.txt $(SETUPS)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps --config-settings editable_mode=compat $(addprefix -e ,$(PACKAGES))
	grep -qF 'ROS_AUTOMATIC_DISCOVERY_RANGE' $(BIN)/activate || echo '$(ACTIVATE_DDS)' >> $(BIN)/activate
	touch $@

demo: $(STAMP)
	$(BIN)/afford team ros2_ws/demo.yaml

# The suite on a pytest-xdist worker per core (tests/conftest.py says how tests share them).
TEST_WORKERS ?= auto
test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) tests

$(DEV_STAMP): $(STAMP) requirements-dev.txt
	$(BIN)/python -m pip install --quiet -r requirements-dev.txt
	touch $@

lint: $(DEV_STAMP)
	$(BIN)/ruff check .

# Build the workspace as a ROS 2 user does, then use the installed `afford` from a
# sourced shell, outside the checkout.
colcon: $(DEV_STAMP)
	cd ros2_ws && ../$(BIN)/colcon build --event-handlers console_direct- --base-paths src
	. ros2_ws/install/setup.sh && cd /tmp && afford solve $(CURDIR)/ros2_ws/demo_scenario.json --planner greedy \
	  && python -c "import afford_bringup, sys; sys.exit(0 if '/install/' in afford_bringup.__file__ else 'not the installed package')"

# The team of ros2_ws/faults_team.yaml under every fault, two seeds (docs/faults.md).
faults: $(STAMP)
	$(BIN)/afford faults ros2_ws/faults_team.yaml --seeds 2 --json faults.json

# The paper's results section: every table and figure, report in study/report.md (resumes).
study: $(STAMP)
	$(BIN)/afford study paper --out study

# BenchMARL, the peer of `afford bench train --peer benchmarl`, is benchmark-only too.
bench-train: $(STAMP)
	$(BIN)/python -m pip install --quiet --no-deps -r requirements-bench.txt
	$(BIN)/afford bench train --peer benchmarl --json bench_train.json

bench-ros: $(STAMP)
	$(BIN)/afford bench ros

# Team sizes against real time, every mode (hosts need root); figures in docs/scale.md.
# The paper's Table 4 suite (docs/planners.md): about 10 minutes on 2 cores; resumable.
bench-planners: $(STAMP)
	$(BIN)/afford bench planners --suite paper --out bench_planners

bench-scale: $(STAMP)
	$(BIN)/afford bench scale --modes single-process processes hosts --json bench_scale.json --png bench_scale.png

# The peers of `afford bench env` (VMAS, mpe2) are benchmark-only: requirements-bench.txt.
bench-env: $(STAMP)
	$(BIN)/python -m pip install --quiet --no-deps -r requirements-bench.txt
	$(BIN)/afford bench env

bench: bench-ros bench-env bench-train

clean:
	rm -rf $(VENV) .pytest_cache ros2_ws/build ros2_ws/install ros2_ws/log
