# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
DEMO_OUT ?= demo_out

.PHONY: demo test data venv clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/uwrange demo --out $(DEMO_OUT)

test: $(STAMP)
	$(BIN)/python -m pytest

data: $(STAMP)
	$(BIN)/uwrange synth dataset calib_data

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
