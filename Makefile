# `make run` and `make test` create .venv when it is missing, then do their job.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
ARGS    ?=
TRAIN   ?= quick

.PHONY: run report report-learners zoo test test-all lint mutation install clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first: the CPU build on local disk (a bare `torch` pulls a multi-GB CUDA build)
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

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
	$(BIN)/pip install -q -e '.[mutation]'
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
