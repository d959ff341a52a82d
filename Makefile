# tcpf: two commands for users, `make demo` and `make test`; both build .venv from nothing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m tcpf_gcs.demo --out out

# Two stages: everything on the simulated clock (and no clock at all) on two workers, then the
# few flights on the wall clock alone, so that no other test competes with their real time.
test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports
	$(PY) -m pytest -n 2 --dist loadgroup --hypothesis-profile=ci -m "not wallclock"
	$(PY) -m pytest --hypothesis-profile=ci -m wallclock

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports

bench: $(STAMP)
	$(PY) -m bench.run_all

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis
