# The two commands of the README. Each creates .venv if it is missing and installs into it, from
# pyproject.toml, what its target needs (the daemon: the package alone; the tests: [test]; the
# bench's figures: [plot]), so they work on a fresh machine.
PYTHON ?= python3
VENV   := .venv
PIP    := $(VENV)/bin/python -m pip install --quiet --disable-pip-version-check
RIG    ?= deploy/rigs/default.toml

.PHONY: run test perf bench clean

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)

$(VENV)/.stamp-base: pyproject.toml | $(VENV)/bin/python
	$(PIP) -e .
	@touch $@

$(VENV)/.stamp-test: pyproject.toml | $(VENV)/bin/python
	$(PIP) -e '.[test]'
	@touch $@

$(VENV)/.stamp-plot: pyproject.toml | $(VENV)/bin/python
	$(PIP) -e '.[plot]'
	@touch $@

run: $(VENV)/.stamp-base
	$(VENV)/bin/hil run $(RIG)

test: $(VENV)/.stamp-test
	$(VENV)/bin/python -m pytest -q

perf: $(VENV)/.stamp-base
	$(VENV)/bin/hil perf loop --rates 500,1000 --seconds 10

bench: $(VENV)/.stamp-plot
	@# exit 5: every run ran and some ended in a fault (seed 000's network on steel does): a finding, not a failure
	$(VENV)/bin/hil bench --out bench --json bench/rows.json; s=$$?; [ $$s -eq 0 ] || [ $$s -eq 5 ]

clean:
	rm -rf $(VENV) runs bench .pytest_cache
