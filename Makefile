# Two commands on a fresh machine: `make demo` and `make test`.
# Each creates the virtual environment (.venv) with pinned versions when missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
OUT ?= out

.PHONY: demo fly test bench validate lint clean

$(BIN)/.installed: pyproject.toml constraints.txt skyfed-gymnasium.pth
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -c constraints.txt -e ".[dev]"
	# An editable install leaves out data files; put the start-up hook that registers
	# skyfed/UavMec-v0 with gymnasium where a regular install puts it.
	$(BIN)/python -c "import shutil, sysconfig; shutil.copy('skyfed-gymnasium.pth', sysconfig.get_paths()['purelib'])"
	touch $@

# The main job: random and manual policies on the 20-UAV paper fleet, both backends.
EPISODES ?= 3
demo: $(BIN)/.installed
	$(BIN)/python scripts/evaluate.py --policy random manual --backend kinematic --episodes $(EPISODES) --out $(OUT)/eval/kinematic --overwrite
	$(BIN)/python scripts/evaluate.py --policy random manual --backend mujoco --episodes $(EPISODES) --out $(OUT)/eval/mujoco --overwrite

fly: $(BIN)/.installed
	$(BIN)/python scripts/fly.py --out $(OUT)/fly --overwrite

test: $(BIN)/.installed
	$(BIN)/python -m pytest

bench: $(BIN)/.installed
	$(BIN)/python scripts/bench.py physics --json
	$(BIN)/python scripts/bench.py env --json
	$(BIN)/python scripts/bench.py render --json

validate: $(BIN)/.installed
	$(BIN)/python scripts/validate_power.py --out $(OUT)/power --overwrite

lint: $(BIN)/.installed
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) $(OUT)
