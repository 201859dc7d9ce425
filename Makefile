# graspfield — two commands do all set-up: `make run` and `make test`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv test lint run clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check .
	OMP_NUM_THREADS=2 $(BIN)/python -m pytest tests

lint: $(STAMP)
	$(BIN)/ruff check .

run: $(STAMP)
	$(BIN)/graspfield serve --host 127.0.0.1 --port 8000

clean:
	rm -rf $(VENV) .pytest_cache
