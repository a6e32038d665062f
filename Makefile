# kneefm: `make demo` (set up + main job on the phantom), `make test` (set up + tests)
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: setup demo test test-fast benchmark experiments tensorboard clean-cache

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) train.py method=fmnet structure=FC

test: setup
	$(PY) -m pytest -q

test-fast: setup
	$(PY) -m pytest -q -m "not slow"

benchmark: setup
	$(PY) experiments/benchmark.py

experiments: setup
	$(PY) experiments/run_all.py

tensorboard: setup
	$(VENV)/bin/tensorboard --logdir logs

clean-cache:
	rm -rf data/cache
