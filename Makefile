# Everything a fresh machine (Python 3.11 + make) needs: `make demo`, `make test`.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# The compiled hot path (setup.py: mypyc where a C compiler exists, else pure Python) is
# rebuilt in place whenever the estimator's source changes, so it never runs stale code.
NATIVE := $(VENV)/.native
NATIVE_SRC := setup.py $(shell find src/navkf -name '*.py')
PURE   := build/pure

.PHONY: demo test lint typecheck unit unit-pure golden native bench bench-latency clean venv wheel can-kernel \
	mutation

venv: $(NATIVE)

$(STAMP): pyproject.toml requirements.lock setup.py
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) on PATH (or make PYTHON=python3)"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip "setuptools>=77"
	$(BIN)/python -m pip install --quiet -c requirements.lock -e '.[dev]'
	touch $(STAMP)

native: $(NATIVE)

$(NATIVE): $(STAMP) $(NATIVE_SRC)
	find src -name '*.so' -delete
	$(BIN)/python setup.py --quiet build_ext --inplace
	@# mypyc leaves an unchanged library untouched: mark it built from today's source
	find src -maxdepth 1 -name '*__mypyc*.so' -exec touch {} +
	touch $(NATIVE)

demo: $(NATIVE)
	$(BIN)/navkf demo --force

# The sdist and, built from it, the wheel (the hot path compiled where a C compiler
# exists, else pure) in dist/: what docs/install.md installs where navkf runs.
wheel: $(STAMP)
	$(BIN)/python -m build --no-isolation --outdir dist .

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks tools setup.py
	$(BIN)/ruff format --check src tests benchmarks tools setup.py

typecheck: $(STAMP)
	$(BIN)/mypy

# The SocketCAN tests' real kernel CAN stack where this kernel has none (tests/uml.py: Debian's
# User-Mode Linux, kmod) and their peer (can-utils): installed with apt-get when missing and
# possible; else the reason is printed and those tests skip saying so.
CAN_KERNEL_PKGS := user-mode-linux kmod can-utils iproute2
can-kernel:
	@if command -v linux.uml >/dev/null && command -v modprobe >/dev/null && \
	    command -v candump >/dev/null && command -v slcand >/dev/null && command -v ip >/dev/null; then :; \
	elif ! command -v apt-get >/dev/null; then \
	  echo "can-kernel: no apt-get here: install $(CAN_KERNEL_PKGS) (or their equivalents) for the SocketCAN tests; they skip without"; \
	elif [ "$$(id -u)" != 0 ] && ! sudo -n true 2>/dev/null; then \
	  echo "can-kernel: not root and no password-less sudo: run 'sudo apt-get install $(CAN_KERNEL_PKGS)' for the SocketCAN tests; they skip without"; \
	else \
	  sudo=$$([ "$$(id -u)" = 0 ] || echo "sudo -n"); \
	  echo "can-kernel: apt-get install $(CAN_KERNEL_PKGS)"; \
	  { $$sudo apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive $$sudo apt-get install -y -q \
	      --no-install-recommends $(CAN_KERNEL_PKGS) >/dev/null; } || \
	  echo "can-kernel: apt-get failed: the SocketCAN tests will skip saying why"; \
	fi

unit: $(NATIVE) can-kernel
	$(BIN)/python -m pytest $(PYTEST_ARGS)

# The pure-Python fallback: a copy of src/ without the compiled modules, first on the path
# (NAVKF_EXPECT_PURE makes the suite check that it really runs pure). It runs every test of
# what the compiled modules compute and of what computes with them (the golden replay of
# tests/replay/test_golden.py among them), the daemon end to end, the driver tests whose
# estimates are checked (PX4 logs, a user DBC) and the fuzzed daemons (MAVLink, CAN); the
# other driver, deployment and fault tests exercise I/O code that is the same in both
# modes and run once, compiled (`make unit-pure PURE_TESTS=tests` runs everything).
PURE_TESTS ?= tests/estimator tests/replay tests/report tests/logs tests/sim tests/identify \
	tests/core/test_pipeline.py tests/core/test_pipeline_values.py tests/core/test_wire.py tests/core/test_bus.py \
	tests/test_demo.py tests/test_demo_figures.py tests/util/test_pacing.py tests/test_imports.py \
	tests/service/test_daemon.py tests/drivers/test_ulog.py tests/drivers/can/test_user_dbc.py \
	tests/drivers/can/test_fuzz_daemon.py tests/drivers/mavlink/test_fuzz_daemon.py
unit-pure: $(NATIVE)
	rm -rf $(PURE) && mkdir -p $(PURE) && cp -r src/navkf $(PURE)/
	find $(PURE) \( -name '*.so' -o -name '__pycache__' \) -prune -exec rm -rf {} +
	NAVKF_EXPECT_PURE=1 PYTHONPATH=$(CURDIR)/$(PURE) $(BIN)/python -m pytest $(PYTEST_ARGS) $(PURE_TESTS)

test: lint typecheck unit unit-pure

# Rewrite the golden estimates tests/replay/test_golden.py pins (after an intended change of
# any estimate: the diff of tests/golden/ is what moved; docs/testing.md)
golden: $(NATIVE)
	$(BIN)/python -m tests.replay.golden tests/golden

# Mutation testing (mutmut), not part of `make test`: it takes minutes per module. Each module
# of tools/mutation_targets.toml is mutated against its own tests; a table of the kills at the
# end (docs/testing.md). `make mutation MODULES=src/navkf/drivers/axis.py` runs one module;
# MUTATION_BUDGET_S bounds each module's run.
MODULES ?=
MUTATION_BUDGET_S ?= 1800
mutation: $(STAMP)
	$(BIN)/python tools/mutation.py --modules "$(MODULES)" --budget-s $(MUTATION_BUDGET_S)

bench: $(NATIVE)
	$(BIN)/python benchmarks/bench_estimator.py
	$(BIN)/python benchmarks/bench_logs.py
	$(BIN)/python benchmarks/bench_replay.py

bench-latency: $(NATIVE)
	$(BIN)/python benchmarks/bench_latency.py --duration 600

clean:
	rm -rf $(VENV) build dist *.egg-info .mypy_cache .pytest_cache .ruff_cache
	find src -name '*.so' -delete
