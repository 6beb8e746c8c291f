# Two commands on a fresh machine: `make demo` and `make test`.
# Each creates the virtual environment (.venv) with pinned versions when missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
OUT ?= out

.PHONY: demo fly test bench validate lint clean

$(BIN)/.installed: pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -c constraints.txt -e ".[dev]"
	# A venv made before the env was registered on import holds a start-up hook whose module is gone.
	rm -f $(VENV)/lib/python3.11/site-packages/skyfed-gymnasium.pth
	touch $@

# The main job: a short SHDRLN training of the 20-UAV paper fleet, then an evaluation of it,
# the shipped fleets (SHDRLN; flat SAC with one network for the fleet, by action index and by Legendre head), random and manual on unseen cities and episodes, both backends.
EPISODES ?= 3
DEMO_EPISODES ?= 8
demo: $(BIN)/.installed
	$(BIN)/python scripts/train.py --algo shdrln --backend kinematic --n-uavs 20 --episodes $(DEMO_EPISODES) --seed 1 --run-dir $(OUT)/demo/shdrln --skills-dir assets/models/skills --shdrln.target-entropy 0.896 --shdrln.init-alpha 1.0 --shdrln.alpha-lr 0.003 --new-cities-every-episode --overwrite
	$(BIN)/python scripts/evaluate.py --policy random manual oracle $(OUT)/demo/shdrln assets/models/shdrln-fleet20 assets/models/shdrln-shared-fleet20 assets/models/sac-shared-fleet20 assets/models/sac-legendre-fleet20 --backend kinematic --episodes $(EPISODES) --seed 1000 --out $(OUT)/eval/kinematic --overwrite
	$(BIN)/python scripts/evaluate.py --policy random manual oracle $(OUT)/demo/shdrln assets/models/shdrln-fleet20 assets/models/shdrln-shared-fleet20 assets/models/sac-shared-fleet20 assets/models/sac-legendre-fleet20 --backend mujoco --episodes $(EPISODES) --seed 1000 --out $(OUT)/eval/mujoco --overwrite

fly: $(BIN)/.installed
	$(BIN)/python scripts/fly.py --out $(OUT)/fly --overwrite

# Two worker processes, one per core here, stealing work from each other at the end;
# plain `pytest` runs the same tests in one.
test: $(BIN)/.installed
	$(BIN)/python -m pytest -n 2 --dist worksteal

bench: $(BIN)/.installed
	$(BIN)/python scripts/bench.py physics --json
	$(BIN)/python scripts/bench.py env --json
	$(BIN)/python scripts/bench.py render --json
	$(BIN)/python scripts/bench.py scaling --json
	$(BIN)/python scripts/bench.py learn --json
	$(BIN)/python scripts/bench.py federate --json
	$(BIN)/python scripts/bench.py train --json

validate: $(BIN)/.installed
	$(BIN)/python scripts/validate_power.py --out $(OUT)/power --overwrite

lint: $(BIN)/.installed
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) $(OUT)

# Federation on a real Flower deployment on loopback (TLS, SuperNode authentication):
# a SuperLink and 3 SuperNodes as separate processes, 2 rounds, compared with the in-process runtime.
.PHONY: flower
flower: $(BIN)/.installed
	OMP_NUM_THREADS=1 $(BIN)/python scripts/flower_demo.py --nodes 3 --rounds 2 --out $(OUT)/flower --overwrite --json
