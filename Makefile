# Build/test entry points for the preisach_ff ROS 2 (Jazzy) ament_python package.
# ROS 2 comes from PyPI wheels into .venv: nothing needs to be sourced.

PYTHON ?= python3
VENV   := .venv
VPY    := $(VENV)/bin/python
PIP    := $(VPY) -m pip
PIP_VERSION := 24.3.1

# ROS environment for `make test` / `make demo` (tests pick their own domain id per test).
ROS_DOMAIN_ID ?= 42
export ROS_DOMAIN_ID
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_HOME := $(CURDIR)/build/ros_home
export ROS_LOG_DIR := $(CURDIR)/build/ros_home/log
export RMW_IMPLEMENTATION := rmw_fastrtps_cpp
export PYTHONUNBUFFERED := 1
# ament_index_python (get_package_share_directory) needs the venv prefix; LD_LIBRARY_PATH is
# set by the wheels' ros_wheels_bootstrapper (.pth, re-execs python once) and must not be set.
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)$(if $(AMENT_PREFIX_PATH),:$(AMENT_PREFIX_PATH))
unexport ROS_LOCALHOST_ONLY

.PHONY: venv lint test test-fast docs docs-rosdoc2 demo soak clean

venv: $(VENV)/.stamp

$(VENV)/.stamp: requirements.txt requirements-dev.txt requirements-docs.txt setup.py setup.cfg
	@$(PYTHON) -c 'import ensurepip, venv' 2>/dev/null || { \
	  echo "$(PYTHON) lacks venv/ensurepip (Debian: apt-get install python3-venv)"; \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && apt-get install -y -qq python3-venv || exit 1; \
	  else exit 1; fi; }
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q pip==$(PIP_VERSION)
	$(PIP) install -q -r requirements-dev.txt
	@# PEP 660 editable: console scripts go to .venv/bin (legacy `setup.py develop` would
	@# honour setup.cfg [develop] script_dir and put them in .venv/lib/preisach_ff).
	$(PIP) install -q --no-deps --no-build-isolation --use-pep517 -e .
	@touch $@

lint: venv
	$(VENV)/bin/flake8 --max-line-length 99 preisach_ff test scripts launch docs setup.py
	$(VENV)/bin/pytest -p no:cacheprovider -q -m linter test

# The manual (docs/, rosdoc2's layout) into build/docs/html: a fresh environment (-E),
# every cross-reference resolved (-n) and warnings as errors (-W); test/test_docs.py runs
# this target (also with DOCS_SRC/DOCS_OUT of its own, to show a broken reference fails).
DOCS_SRC ?= docs
DOCS_OUT ?= build/docs/html
SPHINXOPTS := -E -n -W --keep-going -q
docs: venv
	@mkdir -p $(ROS_LOG_DIR)
	$(VENV)/bin/sphinx-build $(SPHINXOPTS) -c docs -b html $(DOCS_SRC) $(DOCS_OUT)

# The same manual as docs.ros.org builds it: rosdoc2 over the package (its pages in
# $(ROSDOC2_OUT)/docs_output/preisach_ff/; rosdoc2 adds README and package.xml pages).
ROSDOC2_OUT ?= build/rosdoc2
docs-rosdoc2: venv
	@mkdir -p $(ROS_LOG_DIR) $(ROSDOC2_OUT)
	cd $(ROSDOC2_OUT) && PATH="$(CURDIR)/$(VENV)/bin:$$PATH" \
	  $(CURDIR)/$(VENV)/bin/rosdoc2 build --package-path $(CURDIR)

# Two runs at once: the real-time ROS tests (marker ``ros``) on $(ROS_TEST_WORKERS) workers,
# and beside them the CPU-bound tests (all the others) on $(TEST_WORKERS) workers at nice
# $(TEST_NICE), so that those take only the CPU the loops under test leave idle (the
# scheduler gives a nice-19 process about 1.5 % of a core a normal one wants) and the
# loops share the machine at their priority only with one another.  Each test has its
# own ROS_DOMAIN_ID (test/conftest.py), the two runs disjoint blocks of them.  The CPU-bound
# run's report follows the ROS run's; the target fails if either fails.  ``--dist
# loadgroup`` keeps a module marked ``xdist_group`` on one worker, so its module-scoped run
# is made once.  Suites at once on one machine: give each its own ``ROS_TEST_DOMAIN_IDS``
# and ``CPU_TEST_DOMAIN_IDS``.
TEST_WORKERS ?= 2
ROS_TEST_WORKERS ?= 2
TEST_NICE ?= 19
ROS_TEST_DOMAIN_IDS ?= 1-80
CPU_TEST_DOMAIN_IDS ?= 81-101
PYTEST := $(VENV)/bin/pytest -p no:cacheprovider
test: venv
	@mkdir -p $(ROS_LOG_DIR)
	@status=0; cpu_log=build/test-cpu-bound.log; \
	echo 'nice -n $(TEST_NICE) $(PYTEST) -m "not ros" -n $(TEST_WORKERS) --dist loadgroup test > '"$$cpu_log"' &'; \
	PREISACH_FF_DOMAIN_IDS=$(CPU_TEST_DOMAIN_IDS) nice -n $(TEST_NICE) \
	  $(PYTEST) -m 'not ros' -n $(TEST_WORKERS) --dist loadgroup test > $$cpu_log 2>&1 & \
	cpu=$$!; \
	echo '$(PYTEST) -m ros -n $(ROS_TEST_WORKERS) --dist loadgroup test'; \
	PREISACH_FF_DOMAIN_IDS=$(ROS_TEST_DOMAIN_IDS) \
	  $(PYTEST) -m ros -n $(ROS_TEST_WORKERS) --dist loadgroup test || status=$$?; \
	wait $$cpu || status=$$?; \
	echo "== the CPU-bound tests ($$cpu_log):"; cat $$cpu_log; \
	exit $$status

# The inner loop: everything but the tests that start ROS processes (marker ``ros``),
# the slow ones (``slow``: seconds each) and the linters (``linter``: `make lint`), on two
# workers as in `make test`.
TEST_FAST_WORKERS ?= 2
test-fast: venv
	@mkdir -p $(ROS_LOG_DIR)
	$(PYTEST) -m 'not ros and not slow and not linter' -n $(TEST_FAST_WORKERS) --dist loadgroup test

demo: venv
	@mkdir -p $(ROS_LOG_DIR) build/demo
	$(VENV)/bin/preisach-ff demo --out build/demo

# The closed loop at 1 kHz under a CPU hog on every core; `make soak SOAK_S=120` for 2 min.
SOAK_S ?= 600
soak: venv
	@mkdir -p $(ROS_LOG_DIR) build/soak
	$(VPY) scripts/soak.py --duration $(SOAK_S) --out build/soak

clean:
	rm -rf $(VENV) build install log *.egg-info
	find . -name __pycache__ -type d -prune -not -path './.venv/*' -exec rm -rf {} +
