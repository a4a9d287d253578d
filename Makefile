# `make run`: set up .venv and run the main job. `make test`: set up .venv and run the tests.
# `make docs`: set up .venv and build the docs site (mkdocs, --strict) into site/.
# `make lint`: set up .venv and check the tree with ruff.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
# pip's find-links (this machine's wheels, torch's CPU build among them), for uv too; where pip
# has none, torch's CPU wheels come from PyTorch's own index
FIND_LINKS ?= $(or $(PIP_FIND_LINKS),$(shell $(PYTHON) -m pip config get global.find-links 2>/dev/null))
TORCH_INDEX ?= $(if $(FIND_LINKS),,--extra-index-url https://download.pytorch.org/whl/cpu --index-strategy unsafe-best-match)
UV_INSTALL = $(VENV)/bin/uv pip install --python $(PY) --quiet --compile-bytecode --native-tls $(foreach d,$(FIND_LINKS),--find-links $(d)) $(TORCH_INDEX)
OUT ?= out

.PHONY: install run test lint docs bench assets clean browser urdfdom

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	# uv installs the same versions as pip in half its time here (it compiles the .pyc files on every core)
	$(PY) -m pip install --quiet "uv>=0.13,<0.14"
	# exactly torch 2.13.0's CPU wheel (on this disk) first, and pinned again with the rest; "+cpu" so
	# that a machine without it stops here instead of downloading the multi-GB CUDA build
	$(UV_INSTALL) "torch==2.13.0+cpu"
	$(UV_INSTALL) "torch==2.13.0+cpu" -e ".[test,sweep,sb3,zoo,export,demos,hand,docs,lint]"
	# the control step in C++ around Pinocchio's ABA, built once into ~/.cache/finger_rl (the Python step runs without it)
	$(PY) -m finger_rl.sim.native_step
	touch $(STAMP)

install: $(STAMP)

# Chromium for the browser replay test (Debian's package; skipped only where apt cannot run)
browser:
	@command -v chromium >/dev/null 2>&1 || { (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) || echo "note: chromium could not be installed; the browser test will be skipped"; }

# urdfdom's check_urdf for the hand URDF test (Debian's liburdfdom-tools; skipped only where apt cannot run)
urdfdom:
	@command -v check_urdf >/dev/null 2>&1 || { (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq liburdfdom-tools >/dev/null) || echo "note: liburdfdom-tools could not be installed; the check_urdf test will be skipped"; }

run: install
	$(VENV)/bin/finger-rl main --out $(OUT)

test: install browser urdfdom
	$(PY) -m pytest -q

# ruff's lint rules and formatter over the tree (configured in pyproject.toml)
lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# the quick benchmarks (a few minutes in all); each prints its table and writes results/bench/NAME.txt.
# The others, and what each measures: scripts/README.md
bench: install
	$(PY) scripts/bench/bench_controller.py
	$(PY) scripts/bench/bench_dynamics.py --quick
	$(PY) scripts/bench/bench_env.py --quick
	$(PY) scripts/bench/bench_generalist_step.py
	$(PY) scripts/bench/bench_hand.py
	$(PY) scripts/bench/bench_policy.py
	$(PY) scripts/bench/bench_train.py

# the docs site (mkdocs-material, API pages by mkdocstrings): warnings are errors
docs: install
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --quiet --site-dir site

# regenerate the committed urdf/finger.urdf and meshes/ (scale 1.0, paper preset)
assets: install
	$(VENV)/bin/finger-rl urdf --scale 1.0 --out urdf --mesh-dir meshes

clean:
	rm -rf $(VENV) $(OUT) site
