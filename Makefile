# Two commands matter: `make run` and `make test`. Both create .venv on first use.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= out/default

.PHONY: run test bench clean venv figures

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	MPLBACKEND=Agg $(VENV)/bin/pour run --out $(OUT)

# -n auto: one pytest worker per core (pytest-xdist); the suite's runs are independent of each other.
test: $(STAMP)
	MPLBACKEND=Agg $(PY) -m pytest -n auto

bench: $(STAMP)
	$(VENV)/bin/pour bench all --json out/bench.json

clean:
	rm -rf $(VENV) out .pytest_cache

# The README's figures, regenerated from the commands that make them (docs/).
figures: $(STAMP)
	MPLBACKEND=Agg $(VENV)/bin/pour run --out out/default --quiet
	for f in amount primitives belief wrench; do cp out/default/$$f.png docs/rice_150g_$$f.png; done
	MPLBACKEND=Agg $(VENV)/bin/pour run scenarios/rice_shaker_person.toml --out out/shaker --quiet
	cp out/shaker/primitives.png docs/rice_shaker_person_primitives.png
	MPLBACKEND=Agg $(VENV)/bin/pour flowplot --out docs/flow_vs_tilt.png
	$(VENV)/bin/pour render out/default --out docs/default_run.gif --size 480x360 --fps 10 --speed 2 --quiet
	$(PY) -m scenarios.shipped_table > docs/shipped_runs.md
