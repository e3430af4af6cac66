# The two commands a new user types: `make demo` and `make test`.
# Both set up what they need first (system libraries, .venv), idempotently.
.PHONY: setup test demo clean extension

VENV := .venv
OUT ?= out

setup:
	@bash scripts/setup.sh

test: setup
	$(VENV)/bin/python -m pytest -q $(PYTEST_ARGS)

demo: setup
	$(VENV)/bin/lightspeed demo -o $(OUT)/demo

extension: setup
	$(VENV)/bin/python scripts/build_extension.py --out $(OUT)

clean:
	rm -rf $(OUT) .pytest_cache
