# The README's two commands: `make run` (set up + the default experiment) and `make test`; the documentation site
# (docs/, mkdocs.yml): `make docs` and `make docs-serve`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.tcp-installed

.PHONY: run test test-fast test-ros test-search test-cluster coverage lint docs docs-serve setup clean-outputs

$(STAMP): pyproject.toml plugins/lbp/pyproject.toml plugins/cnn/pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# the CPU build of torch first (it lies on local disk), so no dependency can pull a CUDA build
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e ".[test,docs,view]"
	# the alternative stages, each its own distribution registered through the same entry points
	$(BIN)/python -m pip install -q -e plugins/lbp
	$(BIN)/python -m pip install -q -e plugins/cnn
	touch $(STAMP)

setup: $(STAMP)

run: $(STAMP)
	$(BIN)/tcp train $(ARGS)

# the pytest-xdist workers of `make test`: one more than the cores this process may use, since many of its
# tests wait on a process they started (a tcp command, a server, a sweep) while a core is free
# (docs/testing.md, "The test loop")
TEST_WORKERS ?= $(shell $(PYTHON) -c "import os; print(len(os.sched_getaffinity(0)) + 1)")

# the whole suite (a test file stays on one worker, so its module fixtures are built once; the workers share one
# cache, whose entries are built once under their locks); files are handed out longest first, in the order
# tests/conftest.py gives them (LONGEST_FIRST), not by test count. The cluster_ops tests are make
# test-cluster's, the ros tests make test-ros's (docs/testing.md: their own timed steps of .ci/run)
test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder -m "not cluster_ops and not ros and not search" $(ARGS)

# the unit tests: everything but the tests marked slow (docs/testing.md, "The slow marker")
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadfile --no-loadscope-reorder -m "not slow and not cluster_ops and not ros and not search" $(ARGS)

# the ROS 1 node against Debian's ROS (tests/test_ros.py, marked ros: a roscore of their own, rosbag play, the
# node as a process); mostly waiting on ROS's processes, so one worker. Skipped without ROS, failed under
# TCP_REQUIRE_ROS=1 (.ci/run)
test-ros: $(STAMP)
	$(BIN)/python -m pytest -q -p no:xdist -m ros tests/test_ros.py $(ARGS)

# the Optuna searches (tests/test_search.py, marked search: studies of a few trials on data=sim_small, run in the
# test's process, and their resume, failures, interrupt, MLflow runs and the test-row check); one worker
test-search: $(STAMP)
	$(BIN)/python -m pytest -q -p no:xdist -m search tests/test_search.py $(ARGS)

# sweeps on the real SLURM cluster that wait minutes on the scheduler (tests/test_sweep_ops.py): a cluster must be
# running (SLURM_CONF; .ci/run starts one); one at a time, since each needs the node's CPUs free (its jobs RUNNING,
# a time limit counted from a job's start)
test-cluster: $(STAMP)
	$(BIN)/python -m pytest -q -p no:xdist -m cluster_ops tests/test_sweep_ops.py $(ARGS)

# line coverage (pyproject.toml's [tool.coverage.*]): `make test`'s pytest command, with the ros tests (the node's
# lines), under coverage.py, which measures
# the workers and every Python process the tests start too; their data files are combined into coverage/data, the
# report prints the total and the files not fully covered (lowest first), coverage/html/index.html shows every line.
# It fails if a test fails or, on the whole suite (no ARGS), if the total is below fail_under
coverage: $(STAMP)
	$(BIN)/python -m coverage erase
	rm -rf coverage/html
	@status=0; \
	$(BIN)/python -m coverage run -m pytest -q -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder -m "not cluster_ops" $(ARGS) || status=1; \
	$(BIN)/python -m coverage combine -q || exit 1; \
	$(BIN)/python -m coverage html -q --fail-under=0 || status=1; \
	$(BIN)/python -m coverage report $(if $(ARGS),--fail-under=0) || status=1; \
	exit $$status

# the linters, as .ci/run and .pre-commit-config.yaml run them (pyproject.toml's [tool.ruff] and [tool.mypy] say
# over what): all three run, and the target fails if any of them does
lint: $(STAMP)
	@status=0; \
	echo "ruff check"; $(BIN)/ruff check || status=1; \
	echo "ruff format --check"; $(BIN)/ruff format --check || status=1; \
	echo "mypy"; $(BIN)/mypy || status=1; \
	exit $$status

# the documentation site into site/: MkDocs + Material, the API reference from the docstrings (mkdocstrings);
# --strict: a broken link or anchor, a missing ::: target or a docstring the numpy parser refuses fails it
docs: $(STAMP)
	$(BIN)/mkdocs build --strict

# the same site at http://127.0.0.1:8000, rebuilt on every edit of docs/, mkdocs.yml or src/
docs-serve: $(STAMP)
	$(BIN)/mkdocs serve --watch src

clean-outputs:
	rm -rf outputs
