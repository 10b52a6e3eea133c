# capture2mesh — `make run` (set-up + the bundled example) and `make test` are all a newcomer needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
EXAMPLE := out/example-capture
WORK := out/work

.PHONY: setup system-deps run test test-fast bench bench-quick bench-real clean

setup: $(STAMP)

# torch==2.13.0 first on machines without CUDA: its CPU wheel, instead of a multi-GB CUDA build.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	@if command -v nvidia-smi >/dev/null 2>&1; then \
		echo "CUDA machine: torch comes from pyproject's range"; \
	else \
		$(BIN)/pip install --quiet torch==2.13.0; \
	fi
	$(BIN)/pip install --quiet -e ".[dev,ray]"
	touch $(STAMP)

# Real clients for the tests: Blender imports our GLBs, Chromium opens the run report. Debian's
# Blender 3.4 glTF importer needs Debian's NumPy. Installed when missing and apt-get can (as root).
SYSTEM_PACKAGES := blender python3-numpy chromium
system-deps:
	@missing=""; \
	for pkg in $(SYSTEM_PACKAGES); do dpkg -s $$pkg >/dev/null 2>&1 || missing="$$missing $$pkg"; done; \
	if [ -n "$$missing" ]; then \
		echo "installing Debian packages:$$missing"; \
		(DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null 2>&1 || \
		 (apt-get update -qq >/dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null 2>&1)) || \
		echo "could not install$$missing: the tests that need them are skipped"; \
	fi

run: setup
	$(BIN)/capture2mesh example $(EXAMPLE)
	$(BIN)/capture2mesh run $(EXAMPLE)/video.mp4 --work $(WORK) --out out/example.glb
	$(BIN)/capture2mesh status --work $(WORK)

test: setup system-deps
	$(BIN)/ruff check .
	$(BIN)/python -m pytest tests

test-fast: setup system-deps
	$(BIN)/ruff check .
	$(BIN)/python -m pytest tests -m "not slow"

# The poses benchmark compares against Debian's COLMAP 3.8 CLI; it is skipped where none can be installed.
bench: setup
	@command -v colmap >/dev/null 2>&1 || (apt-get install -y -qq colmap >/dev/null 2>&1 || \
		(apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq colmap >/dev/null 2>&1)) || \
		echo "colmap CLI not installable here: the COLMAP comparison is skipped"
	$(BIN)/python benchmarks/run.py

bench-quick: setup
	$(BIN)/python benchmarks/run.py --quick

# The real captures of ../shared/data/real and the watch photos, no flags, plain and Hi-NeuS (about an hour on 2 cores).
bench-real: setup
	$(BIN)/python benchmarks/run.py --real

clean:
	rm -rf out capture2mesh-work .pytest_cache
	find . -name __pycache__ -prune -exec rm -rf {} +
