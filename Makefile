# make test / make demo set up .venv from nothing (Debian libusb for open3d included)
# and are idempotent: the venv is rebuilt only when pyproject.toml changes.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO_OUT ?= demo_out
PYTEST_ARGS ?=

export HF_HUB_OFFLINE := 1
export MPLBACKEND := Agg

.PHONY: test test-all demo wheel venv sysdeps clean

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory sysdeps
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON)"; exit 1; }
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
	$(BIN)/python -m pip install -q -e '.[test]' 2>&1 | grep -v "is ignored: it is neither" || true
	$(BIN)/python -c "import vinedata, training, skeleton, open3d, torch" 
	@touch $@

venv: $(STAMP)

sysdeps:
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0; then \
		echo "installing libusb-1.0-0 (open3d needs it)"; \
		(apt-get update -qq && apt-get install -y -qq libusb-1.0-0) >/dev/null; \
	fi

test: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" -q $(PYTEST_ARGS)

test-all: $(STAMP)
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

demo: $(STAMP)
	$(BIN)/vine demo $(DEMO_OUT) --overwrite

# dist/vineskel-*.whl with the shipped checkpoint and configs inside (tests/test_wheel.py,
# marked slow, installs one into a fresh venv and runs the demo from it)
wheel: $(STAMP)
	$(BIN)/python -m pip wheel -q --no-deps --no-build-isolation . -w dist

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache build dist
