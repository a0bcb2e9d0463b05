# Developer entry points. `make demo` flies the paper's Example 2 with the ROS graph against the
# twin in real time, then in lockstep both examples, the Section V experiment and the missions of
# config/scenarios/missions.yaml, each ending with a verdict; `make test` runs every test layer
# (`make test-fast` skips the slow ones). `make` alone builds .venv.

VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip --disable-pip-version-check
STAMP := $(VENV)/.installed
PKG := aerial_manip_ros
SHARE := $(VENV)/share/$(PKG)
INSTALL_CHECK := import $(PKG), rclpy; \
	from ament_index_python.packages import get_package_share_directory as share; \
	print("$(PKG): code in", $(PKG).__path__[0], "- share in", share("$(PKG)"))
RESULTS ?= results
SCENARIOS := config/scenarios/example1_jal.yaml config/scenarios/example2_oa.yaml \
	config/scenarios/section5_experiment.yaml config/scenarios/missions.yaml
PYTEST_ARGS ?=

# DDS discovery stays on this host, whatever the recipe starts.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
# The venv is an ament prefix (the ROS wheels index their packages in it, and so does the
# stamp rule for this one): get_package_share_directory looks there only if told.
export AMENT_PREFIX_PATH := $(abspath $(VENV))$(if $(AMENT_PREFIX_PATH),:$(AMENT_PREFIX_PATH))

.DEFAULT_GOAL := $(STAMP)
.PHONY: demo test test-fast faults bench colcon-check jazzy-check clean distclean

# Editable install: code edits apply at once. PEP 660 editable installs leave out setup.py's
# data_files, so the rule indexes the package in the venv itself, its share/ linked to the
# work tree (as `colcon build --symlink-install` does).
$(STAMP): requirements.txt setup.py setup.cfg package.xml
	python3 -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet -r requirements.txt
	$(PIP) install --quiet -e .
	mkdir -p $(VENV)/share/ament_index/resource_index/packages $(SHARE)
	touch $(VENV)/share/ament_index/resource_index/packages/$(PKG)
	ln -sfn $(CURDIR)/package.xml $(CURDIR)/config $(CURDIR)/launch $(SHARE)/
	cd / && $(abspath $(PY)) -c '$(INSTALL_CHECK)'
	test -x $(VENV)/bin/aerial-manip-sim
	test -x $(VENV)/bin/aerial-manip-bringup
	touch $@

demo: $(STAMP)
	@echo "== Example 2 flown by the ROS graph (five node processes) against the twin"
	$(VENV)/bin/aerial-manip-bringup --fly --out $(RESULTS)/graph_example2
	@for scenario in $(SCENARIOS); do \
		echo "== $$scenario in lockstep (no ROS)"; \
		$(VENV)/bin/aerial-manip-sim $$scenario --out $(RESULTS) || exit 1; \
	done
	@echo "Results: $(RESULTS)/<run>/ with metrics.json and PNG figures:"
	@ls -d $(RESULTS)/*/

test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

test-fast: $(STAMP)
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

# The fault campaign: every fault of the README's failsafe table injected into the twin; one row
# per fault, the wall time, a verdict; exits 1 unless every fault was handled as designed.
faults: $(STAMP)
	$(VENV)/bin/aerial-manip-faults --out $(RESULTS)/faults $(FAULTS_ARGS)

# Every benchmark and the twin sweeps in one run: results/bench/results.json, doc/benchmarks.md
# (the table, timings also as ratios to a reference workload of the same run) and its plots;
# a verdict at the end (exit 1 if a part failed). BENCH_ARGS=--quick: the reduced grid.
bench: $(STAMP)
	$(PY) bench/suite.py $(BENCH_ARGS)

colcon-check: $(STAMP)
	VENV=$(abspath $(VENV)) bash .ci/colcon_check.sh

# The package through a real ROS 2 Jazzy command line (ros2 launch/topic/param/service/lifecycle,
# colcon build and test): JAZZY_ENV is the script that puts it on the path (/opt/ros/jazzy/
# setup.bash, or the env.sh of /work/shared/tools/ros2-cli-env.sh). Not part of `make test`: CI
# has no ROS command line. Needs no .venv, and runs without it in AMENT_PREFIX_PATH.
JAZZY_ENV ?= /tmp/jazzy/env.sh
jazzy-check:
	p="$${AMENT_PREFIX_PATH#$(abspath $(VENV))}"; \
	AMENT_PREFIX_PATH="$${p#:}" bash test/jazzy/check_cli.sh $(JAZZY_ENV)

clean:
	rm -rf build install log .pytest_cache .ruff_cache *.egg-info
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
