# ctrljax: `make demo` sets everything up and runs the main job; `make test` runs the tests.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test venv bench bench-quick notebooks clean

venv: $(STAMP)

# constraints.txt pins every dependency to the versions the README's numbers were measured with.
# uv (pinned in constraints.txt too) installs the same versions as pip in ~10 s instead of ~90 s here
# (README "Dependencies"); where uv cannot be had, pip installs them.
$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -c constraints.txt uv && $(PY) -m uv pip install -q --python $(PY) -c constraints.txt -e '.[test]' \
	  || $(PY) -m pip install -q -c constraints.txt -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m ctrljax feasibility --example ex1 --out out/feasibility-ex1
	$(PY) -m ctrljax simulate --example ex1-feasible --controller all --out out/ex1-feasible
	$(PY) -m ctrljax simulate --example ex2 --out out/ex2
	@echo "figures and metrics: out/ex1-feasible (three controllers), out/ex2, out/feasibility-ex1"

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder --durations=15

bench: $(STAMP)
	$(PY) -m benchmarks.run

bench-quick: $(STAMP)
	$(PY) -m benchmarks.run --quick

notebooks: $(STAMP)
	$(PY) -m pip install -q -c constraints.txt -e '.[notebooks]' jupyterlab
	$(VENV)/bin/jupyter lab notebooks/

clean:
	rm -rf out .pytest_cache
