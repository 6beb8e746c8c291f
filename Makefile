# Two commands on a fresh machine: `make demo` and `make test`.
# Each creates the virtual environment (.venv) with pinned versions when missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
OUT ?= out

.PHONY: demo test bench validate lint clean

$(BIN)/.installed: pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -c constraints.txt -e ".[dev]"
	touch $@

demo: $(BIN)/.installed
	$(BIN)/python scripts/demo.py --out $(OUT)/demo

test: $(BIN)/.installed
	$(BIN)/python -m pytest

bench: $(BIN)/.installed
	$(BIN)/python scripts/bench.py physics --json

validate: $(BIN)/.installed
	$(BIN)/python scripts/validate_power.py --out $(OUT)/power

lint: $(BIN)/.installed
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) $(OUT)
