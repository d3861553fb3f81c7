# Photogrammetry Lab — set-up and the two main commands.
#   make sample   create .venv (pinned requirements) and run the main job on the embedded sample
#   make test     create .venv and run the whole test suite (this is what .ci/run calls)
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
OUT    ?= out/sample

.PHONY: venv sample test bench clean

venv: $(VENV)/.installed

$(VENV)/.installed: requirements.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $@

sample: venv
	$(PY) blend_samples/pipeline.py --out $(OUT)

test: venv
	$(PY) -m pytest -q

bench: venv
	@ls benchmarks/*.py >/dev/null 2>&1 && for b in benchmarks/bench_*.py; do $(PY) $$b; done || echo "no benchmarks yet"

clean:
	rm -rf out .pytest_cache

.PHONY: addon
# the installable extension, one zip per platform: dist/photogrammetry_lab-<version>-<platform>.zip
# (engine + that platform's wheels; docs/packaging.md); e.g. `make addon PLATFORMS=linux-x64`
PLATFORMS ?= linux-x64,windows-x64,macos-arm64
addon: venv
	$(PY) tools/build_addon.py --platforms $(PLATFORMS)
