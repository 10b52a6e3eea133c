# capture2mesh — `make run` (set-up + the bundled example) and `make test` are all a newcomer needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
EXAMPLE := out/example-capture
WORK := out/work

.PHONY: setup run test test-fast bench clean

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
	$(BIN)/pip install --quiet -e ".[dev]"
	touch $(STAMP)

run: setup
	$(BIN)/capture2mesh example $(EXAMPLE)
	$(BIN)/capture2mesh run $(EXAMPLE)/video.mp4 --work $(WORK)
	$(BIN)/capture2mesh status --work $(WORK)

test: setup
	$(BIN)/python -m pytest tests

test-fast: setup
	$(BIN)/python -m pytest tests -m "not slow"

bench: setup
	$(BIN)/python benchmarks/run.py

clean:
	rm -rf out capture2mesh-work .pytest_cache
	find . -name __pycache__ -prune -exec rm -rf {} +
