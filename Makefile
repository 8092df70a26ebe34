# The two commands of the README. Both create .venv if it is missing and install the project
# into it from pyproject.toml, so they work on a fresh machine.
PYTHON ?= python3
VENV   := .venv
STAMP  := $(VENV)/.installed-stamp
RIG    ?= deploy/rigs/default.toml

.PHONY: run test perf bench clean

$(STAMP): pyproject.toml
	@test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --disable-pip-version-check -e '.[test]'
	@touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/hil run $(RIG)

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

perf: $(STAMP)
	$(VENV)/bin/hil perf loop --rates 500,1000 --seconds 10

bench: $(STAMP)
	$(VENV)/bin/hil bench --out bench --json bench/rows.json

clean:
	rm -rf $(VENV) runs bench .pytest_cache
