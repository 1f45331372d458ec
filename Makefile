# Everything a fresh machine with Python 3.11 and make needs: `make demo`, `make test`.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3 2>/dev/null)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DEMO_DIR ?= demo_output

.PHONY: venv test test-ray test-slow lint demo bench fuzz clean

$(PY):
	@test -n "$(PYTHON)" || { echo "error: no python3.11 on PATH; install Python 3.11 or run make PYTHON=/path/to/python3.11"; exit 1; }
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(PY) pyproject.toml
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test]"
	@touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(PY) -m ruff check src tests benchmarks
	$(PY) -m mypy
	$(PY) -m pytest -q
	$(MAKE) test-ray

# Ray tests inside a loopback-only network namespace (they skip without Ray or a namespace)
test-ray: $(STAMP)
	tests/ray_netns.sh $(PY) -m pytest -q tests/test_batch_ray.py

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

lint: $(STAMP)
	$(PY) -m ruff check src tests benchmarks
	$(PY) -m ruff format --check src tests benchmarks

demo: $(STAMP)
	$(PY) -m chimera demo --output-dir $(DEMO_DIR)

bench: $(STAMP)
	$(PY) benchmarks/pgo.py

# Coverage-guided fuzzing of every reader (atheris/libFuzzer), FUZZ_SECONDS per target; not part
# of `make test`. Findings (crash-*, oom-*, timeout-*) and the grown corpus go to build/fuzz/.
FUZZ_SECONDS ?= 30
FUZZ_TARGETS := $(patsubst fuzz/fuzz_%.py,%,$(wildcard fuzz/fuzz_*.py))
fuzz: $(STAMP)
	$(PY) -m pip install --quiet -e ".[fuzz]"
	@for t in $(FUZZ_TARGETS); do \
	  mkdir -p build/fuzz/$$t; \
	  echo "fuzz $$t: $(FUZZ_SECONDS) s"; \
	  $(PY) fuzz/fuzz_$$t.py build/fuzz/$$t fuzz/seeds/$$t -max_total_time=$(FUZZ_SECONDS) \
	    -rss_limit_mb=1024 -timeout=10 -max_len=65536 -artifact_prefix=build/fuzz/$$t- \
	    -print_final_stats=1 || exit 1; \
	done

clean:
	rm -rf $(VENV) $(DEMO_DIR) build *.egg-info src/*.egg-info
