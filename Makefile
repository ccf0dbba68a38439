# Scan Planner: `make demo` plans a scan of Suzanne; `make test` runs both test tiers.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.requirements-installed

LTS_VENV := .venv-lts
LTS_PY := $(LTS_VENV)/bin/python
LTS_STAMP := $(LTS_VENV)/.requirements-installed
BLENDER_EXT = $$($(PY) -c "import bpy, os; print(os.path.join(os.path.dirname(bpy.__file__), '..', '..', 'addons_core', 'bl_pkg', 'cli', 'blender_ext.py'))")

.PHONY: demo test test-core test-blender test-lts extension benchmark validate clean

$(STAMP): requirements.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -r requirements.txt
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p out
	$(PY) addon/cli.py plan --scale 0.1 --sensor triangulation \
		--out out/plan.json --blend out/plan.blend --render out/plan.png

test: $(STAMP)
	$(PY) -m pytest -q tests

$(LTS_STAMP): requirements-lts.txt
	test -x $(LTS_PY) || $(PYTHON) -m venv $(LTS_VENV)
	$(LTS_PY) -m pip install --quiet -r requirements-lts.txt
	touch $(LTS_STAMP)

# The blender tier again against Blender 4.2 LTS, the manifest's blender_version_min, but for the files that test
# the planner's own logic through the command line (input checks, atomic writes, verification and ICP figures,
# the report's page, nbv), which does not change with Blender's version: the Blender parts they use (importers,
# renders, .blend files, operators, panels, the extension's install) are tested here by the other files.
LTS_SAME_ON_ANY_BLENDER := test_bad_input test_sizes_and_writes test_verify_cli test_report test_nbv_cli
test-lts: $(LTS_STAMP)
	$(LTS_PY) -m pytest -q tests/blender $(foreach t,$(LTS_SAME_ON_ANY_BLENDER),--ignore=tests/blender/$(t).py)

# dist/scan_planner-<version>.zip (any platform, no wheels) and dist/scan_planner-<version>-<platform>.zip for
# linux_x64, windows_x64, macos_arm64, macos_x64 bundling the accelerators' wheels (downloaded into build/wheels),
# built by Blender's own extension builder; see tools/build_extension.py.
extension: $(STAMP)
	$(PY) tools/build_extension.py --builder $(BLENDER_EXT) --output-dir dist

test-core: $(STAMP)
	$(PY) -m pytest -q tests/core

test-blender: $(STAMP)
	$(PY) -m pytest -q tests/blender

benchmark: $(STAMP)
	$(PY) benchmarks/measurability.py

validate: $(STAMP)
	$(PY) $(BLENDER_EXT) validate .

clean:
	rm -rf out dist build .pytest_cache
