# User-facing targets: demo, test. Both create .venv on first use and are idempotent.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test docs benchmark bench-peers benchmark-offpolicy benchmark-onpolicy benchmark-sweeps benchmark-crash clean

$(BIN)/python:
	$(shell command -v $(PYTHON) >/dev/null 2>&1 && echo $(PYTHON) || echo python3) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# Reinstall only when the package metadata changes.
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/pglab demo --out demo-output

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist worksteal -q --durations=30

# The API reference from the docstrings (mkdocs.yml: mkdocstrings), into docs/_build/. --strict
# fails the build on a broken cross-reference or a documented parameter the signature
# lacks; quiet when it succeeds. (The env var silences mkdocs-material's banner.)
docs: $(STAMP)
	@NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet

benchmark: $(STAMP)
	$(BIN)/python benchmarks/theory_speed.py

# Peers for the deep-RL benchmarks (Stable-Baselines3 on torch) live in their own venv:
# torch is never a pglab dependency.
BENCH := .venv-bench

$(BENCH)/.installed: benchmarks/requirements-peers.txt
	$(shell command -v $(PYTHON) >/dev/null 2>&1 && echo $(PYTHON) || echo python3) -m venv $(BENCH)
	$(BENCH)/bin/pip install --quiet -r benchmarks/requirements-peers.txt
	touch $@

bench-peers: $(BENCH)/.installed

# Sweep backends side by side on a slice of the TD3-ALD study (no peer needed).
benchmark-sweeps: $(STAMP)
	$(BIN)/python benchmarks/sweep_speed.py --repeats 2

# The long crash-consistency harness: 200+ SIGKILLs at named points and random instants.
benchmark-crash: $(STAMP)
	$(BIN)/python benchmarks/crash_kills.py

benchmark-offpolicy: $(STAMP) $(BENCH)/.installed
	$(BIN)/python benchmarks/offpolicy_speed.py --torch-threads 0,1

benchmark-onpolicy: $(STAMP) $(BENCH)/.installed
	$(BIN)/python benchmarks/onpolicy_speed.py --torch-threads 0,1

clean:
	rm -rf $(VENV) $(BENCH) demo-output .pytest_cache
