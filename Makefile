# The two commands a new user types: `make demo` and `make test`.
# Both set up what they need first (system libraries, .venv), idempotently.
.PHONY: setup test demo clean extension

VENV := .venv
OUT ?= out

setup:
	@bash scripts/setup.sh

# Test files are spread over TEST_WORKERS processes (pytest-xdist; a file stays on one,
# so its module fixtures are made once): on 2 cores most of the suite is one Python
# thread, and two processes took it from 22-27 min to 18 min. TEST_WORKERS=0: one process.
TEST_WORKERS ?= 2

test: setup
	$(VENV)/bin/python -m pytest -q --durations=25 -n $(TEST_WORKERS) --dist loadfile $(PYTEST_ARGS)

demo: setup
	$(VENV)/bin/lightspeed demo -o $(OUT)/demo

# One zip per platform in $(OUT)/ (lightspeed-<version>-<platform>.zip), each checked,
# and this machine's installed, rendered (F12) and unregistered through bpy. Wheels are
# downloaded from the package index. EXTENSION_ARGS="--platforms linux-x64 --no-verify".
extension: setup
	$(VENV)/bin/python scripts/build_extension.py --out "$(abspath $(OUT))" $(EXTENSION_ARGS)

clean:
	rm -rf $(OUT) .pytest_cache
