# The two README commands.  Both run scripts/bootstrap.sh first, which sets up
# a fresh machine (libllvm19 + .venv) and does nothing when already set up.
.PHONY: demo test test-fast lint bootstrap

DEMO_OUT ?= runs/demo

bootstrap:
	@scripts/bootstrap.sh

demo: bootstrap
	.venv/bin/mirrorlab demo --out $(DEMO_OUT)

test: bootstrap lint
	.venv/bin/python -m pytest -n 2 -q

# pyflakes and pycodestyle (pyproject.toml [tool.ruff])
lint: bootstrap
	.venv/bin/ruff check mirrorlab tests scripts benchmarks examples

# the fast lane: every stage, without the tests marked slow (README "Tests")
test-fast: bootstrap
	.venv/bin/python -m pytest -n 2 -q -m "not slow"
