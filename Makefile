# Three commands from a fresh clone:
#   make demo   TD3-LSTM and the NMPC on the square: metric table, traces and plots in runs/
#   make test   the fast tier of the tests, on $(WORKERS) processes (a few minutes)
#   make check  every test, the slow tier (@pytest.mark.slow) included, then ruff's lint and
#               format checks; prints the 20 slowest tests
# Each creates the virtual environment $(VENV) on first use (the CPU build of PyTorch
# first, then this project with the extras $(EXTRAS)) and reuses it afterwards. The stamp
# file in $(VENV) is named by a hash of pyproject.toml and the install settings, so editing
# either reinstalls into the same environment. Needs python3 (with venv and pip) and make.
#
# Settings (make VAR=value): PYTHON, VENV (CI uses .venv-ci), TORCH (the pinned torch),
# TORCH_PIP_ARGS (e.g. --index-url https://download.pytorch.org/whl/cpu where plain pip
# would pick a CUDA build), EXTRAS, WORKERS (pytest-xdist processes; 2 cores here).

PYTHON ?= python3
VENV ?= .venv
TORCH ?= torch==2.13.0
TORCH_PIP_ARGS ?=
EXTRAS ?= dev,deploy,tune,cluster,fast
WORKERS ?= 2

BIN := $(VENV)/bin
SETTINGS := $(TORCH) $(TORCH_PIP_ARGS) $(EXTRAS)
KEY := $(shell $(PYTHON) -c "import hashlib, sys; print(hashlib.sha256(open('pyproject.toml', 'rb').read() + sys.argv[1].encode()).hexdigest()[:12])" "$(SETTINGS)")
STAMP := $(VENV)/.installed-$(KEY)

.PHONY: demo test slow lint check venv

demo: $(STAMP)
	$(BIN)/python -m scenarios.square --controller td3_lstm

# pyproject.toml's addopts deselect the slow tier; check selects both tiers explicitly.
test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(WORKERS) --durations=10

# The slow tier holds the longest checks, so its 20 slowest are the suite's 20 slowest.
slow: $(STAMP)
	$(BIN)/python -m pytest -q -n $(WORKERS) -m slow --durations=20

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

check: test slow lint

venv: $(STAMP)

$(STAMP):
	@test -n "$(KEY)" || { echo "make: $(PYTHON) not found; set PYTHON=/path/to/python3" >&2; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	rm -f $(VENV)/.installed-*
	$(BIN)/python -m pip install --upgrade pip
	$(BIN)/python -m pip install $(TORCH_PIP_ARGS) "$(TORCH)"
	$(BIN)/python -m pip install -e ".[$(EXTRAS)]"
	touch $@
