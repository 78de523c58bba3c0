# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
NETNS := tools/netns-run
STAMP := $(VENV)/.installed
# numba's on-disk caches of every kernel (occ-mocap warm-up), redone when a source changes: a
# node then starts without compiling anything (tests/test_jit_cache.py checks it).
WARM := $(VENV)/.warm
# tf2_msgs (no wheel exists) built into the venv from the ROS wheels' interface generators, so
# that the nodes publish /tf and /tf_static live. Without a compiler it is left out, loudly:
# everything else works, the nodes say they publish no transforms, and the tests of it skip.
TF2 := $(VENV)/.tf2_msgs
SOURCES := $(shell find src -name '*.py' 2>/dev/null)

.PHONY: install demo test test-soak test-two-hosts lint bench mutation clean ros-ws

install: $(WARM) $(TF2)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip >/dev/null
	$(PY) -m pip install -e '.[test]'
	touch $(STAMP)

$(TF2): $(STAMP) tools/build-tf2-msgs
	tools/build-tf2-msgs $(VENV) $(VENV) >/dev/null || echo 'WARNING: tf2_msgs was not built (see above): the nodes will publish no /tf or /tf_static; output.mcap still has both'
	touch $(TF2)

$(WARM): $(STAMP) $(SOURCES)
	$(VENV)/bin/occ-mocap warm-up --quiet
	touch $(WARM)

demo: $(WARM) $(TF2)
	$(NETNS) $(VENV)/bin/occ-mocap demo

test: $(WARM) $(TF2)
	$(NETNS) $(PY) -m pytest -q -m 'not soak'

# Minutes of the graph under a looping flood with the fusion node restarted (OCC_SOAK_S=120).
test-soak: $(WARM) $(TF2)
	$(NETNS) $(PY) -m pytest -q -s -m soak

# The two-host recipe (network namespaces joined by a veth pair; see the README).
test-two-hosts: $(WARM) $(TF2)
	$(NETNS) $(PY) -m pytest -q -m two_hosts

# The repository as a ROS 2 workspace: colcon builds the five ament_python packages into ws/
# (source ws/install/setup.sh, then run e.g. ws/install/occ_fusion/lib/occ_fusion/occ_fusion_node).
ros-ws: $(STAMP)
	$(VENV)/bin/colcon --log-base ws/log build --base-paths src --build-base ws/build \
		--install-base ws/install

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests

# Mutation testing of the core algorithm modules (about 30 minutes on 2 cores; not in `make test`):
# per-module killed / timeout / survived in build/mutation/report.txt. See tools/mutation.py.
mutation: $(STAMP)
	$(PY) -m pip install -e '.[mutation]' >/dev/null
	nice -n 19 $(PY) tools/mutation.py

clean:
	rm -rf $(VENV) build ws mutants src/*.egg-info
	find src -name '*.nbi' -o -name '*.nbc' | xargs rm -f
