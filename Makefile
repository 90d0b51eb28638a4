# Two commands from a fresh clone:
#   make demo   TD3-LSTM and the NMPC on the square: metric table, traces and plots in runs/
#   make test   the test suite
# Each creates the virtual environment $(VENV) on first use (the CPU build of PyTorch
# first, then this project with the extras $(EXTRAS)) and reuses it afterwards. The stamp
# file in $(VENV) is named by a hash of pyproject.toml and the install settings, so editing
# either reinstalls into the same environment. Needs python3 (with venv and pip) and make.
#
# Settings (make VAR=value): PYTHON, VENV (CI uses .venv-ci), TORCH (the pinned torch),
# TORCH_PIP_ARGS (e.g. --index-url https://download.pytorch.org/whl/cpu where plain pip
# would pick a CUDA build), EXTRAS.

PYTHON ?= python3
VENV ?= .venv
TORCH ?= torch==2.13.0
TORCH_PIP_ARGS ?=
EXTRAS ?= dev,deploy,tune,cluster,fast

BIN := $(VENV)/bin
SETTINGS := $(TORCH) $(TORCH_PIP_ARGS) $(EXTRAS)
KEY := $(shell $(PYTHON) -c "import hashlib, sys; print(hashlib.sha256(open('pyproject.toml', 'rb').read() + sys.argv[1].encode()).hexdigest()[:12])" "$(SETTINGS)")
STAMP := $(VENV)/.installed-$(KEY)

.PHONY: demo test venv

demo: $(STAMP)
	$(BIN)/python -m scenarios.square --controller td3_lstm

test: $(STAMP)
	$(BIN)/python -m pytest -q

venv: $(STAMP)

$(STAMP):
	@test -n "$(KEY)" || { echo "make: $(PYTHON) not found; set PYTHON=/path/to/python3" >&2; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	rm -f $(VENV)/.installed-*
	$(BIN)/python -m pip install --upgrade pip
	$(BIN)/python -m pip install $(TORCH_PIP_ARGS) "$(TORCH)"
	$(BIN)/python -m pip install -e ".[$(EXTRAS)]"
	touch $@
