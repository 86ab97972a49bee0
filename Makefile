# `make run` and `make test` create .venv when it is missing, then do their job.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
ARGS    ?=
TRAIN   ?= quick

.PHONY: run report report-learners zoo test test-all lint lock mutation install clean

# uv (bootstrapped from pip) installs the pinned versions of requirements.lock, compiled to bytecode
# (PYTHONDONTWRITEBYTECODE=1 machines would otherwise recompile every import); torch is its CPU
# build from this machine's disk (/opt/wheels, where pip looks too; PyPI's torch pulls CUDA)
# (elsewhere the CPU build comes from PyTorch's own index: untested here, where only PyPI is reachable)
WHEELS  := $(wildcard /opt/wheels)
TORCH   := $(if $(WHEELS),--find-links $(WHEELS),--extra-index-url https://download.pytorch.org/whl/cpu)
UV      := $(BIN)/uv
UVPIP   := $(UV) pip install -q --compile-bytecode --python $(BIN)/python $(TORCH)

$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	test -x $(UV) || $(BIN)/pip install -q uv==0.13.15
	$(UVPIP) -r requirements.lock
	$(UVPIP) --no-deps -e .
	touch $(STAMP)

# re-pin requirements.lock after a change to pyproject.toml's dependencies
lock: $(STAMP)
	$(UV) pip compile -q pyproject.toml --extra dev -c constraints.txt --python-version 3.11 \
		--python-platform x86_64-manylinux_2_28 $(TORCH) --no-emit-find-links --no-emit-index-url \
		-o requirements.lock

install: $(STAMP)

run: $(STAMP)
	$(BIN)/python train.py $(ARGS)

# the paper's figures and tables into outputs/report/ (TRAIN=paper: the paper's DDPG protocol)
report: $(STAMP)
	$(BIN)/python report.py train=$(TRAIN) $(ARGS)

# is RL's fragility inherent? every learner × training distribution × 10 seeds beside AQC and AC
report-learners: $(STAMP)
	$(BIN)/python report.py experiment=learners $(ARGS)

# rebuild the shipped DDPG policies (rl_vs_aqc/zoo/: seeds 0-4 of the default quick preset)
zoo: $(STAMP)
	$(BIN)/python -m rl_vs_aqc.zoo

# the tests are single-threaded (tests/conftest.py): one pytest-xdist worker per core, at most 4
test: $(STAMP)
	$(BIN)/python -m pytest -n auto --maxprocesses=4

test-all: $(STAMP)
	$(BIN)/python -m pytest -m '' -n auto --maxprocesses=4

# mutmut over the math core (pyproject's [tool.mutmut]) from a clean mutants/; not part of CI
mutation: $(STAMP)
	$(UVPIP) -e '.[mutation]'
	rm -rf mutants
	$(BIN)/mutmut run --max-children $$(nproc)
	$(BIN)/mutmut export-cicd-stats
	$(BIN)/python tools/mutation_score.py

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports

clean:
	rm -rf $(VENV) outputs mutants .pytest_cache .ruff_cache
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
