# The README's commands. Every target sets itself up first, so a clean clone needs nothing by hand.
PY := .venv/bin/python
PYTEST_ARGS ?=
DEMO_ARGS ?=

.PHONY: setup test demo bench lint fast compose-smoke

setup:
	@scripts/setup.sh

test: setup
	$(PY) -m pytest $(PYTEST_ARGS)

fast: setup
	$(PY) -m pytest -m "not slow and not e2e" $(PYTEST_ARGS)

demo: setup
	.venv/bin/spherelabel demo $(DEMO_ARGS)

bench: setup
	.venv/bin/spherelabel bench all --json docs/bench/latest.json

# The compose deployment under podman, for real (minutes; not part of `make test`): docs/deploy.md.
compose-smoke: setup
	scripts/compose-smoke.sh

lint: setup
	$(PY) -m ruff check spherelabel contracts models server workers client experiments app tests scripts
	$(PY) -m ruff format --check spherelabel contracts models server workers client experiments app tests scripts
	$(PY) -m mypy
