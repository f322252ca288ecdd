# Two entry points for a fresh machine: `make demo` and `make test` (see README.md).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip --disable-pip-version-check -q
STAMP  := $(VENV)/.installed
MS_STAMP := $(VENV)/.installed-maniskill
MUT_STAMP := $(VENV)/.installed-mutation
DIST_STAMP := $(VENV)/.installed-distributed
DOCS_STAMP := $(VENV)/.installed-docs
EX_STAMP := $(VENV)/.installed-examples

.PHONY: demo lint test test-slow test-gpu bench clean setup maniskill mutation distributed docs examples results

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -c constraints.txt torch==2.13.0
	$(PIP) install -c constraints.txt -e ".[test]"
	touch $(STAMP)

# The optional ManiSkill3 extra, and the Vulkan driver SAPIEN needs (system packages, root + apt).
$(MS_STAMP): $(STAMP)
	bash .ci/install-vulkan.sh
	$(PIP) install -c constraints.txt -e ".[test,maniskill]"
	touch $(MS_STAMP)

maniskill: $(MS_STAMP)

# The optional Ray extra (evaluate --workers N); the tests of torchrl_stl.distributed need it.
$(DIST_STAMP): $(STAMP)
	$(PIP) install -c constraints.txt -e ".[test,distributed]"
	touch $(DIST_STAMP)

distributed: $(DIST_STAMP)

# The optional examples extra (gymnasium-robotics and MuJoCo): examples/pointmaze and its test
$(EX_STAMP): $(STAMP)
	$(PIP) install -c constraints.txt -e ".[test,examples]"
	touch $(EX_STAMP)

examples: $(EX_STAMP)

# The documentation site (mkdocs.yml; the API reference comes from the docstrings, docs/hooks/ adapts
# them): built with --strict, so a broken reference or link fails; `make test` builds it first.
$(DOCS_STAMP): $(STAMP)
	$(PIP) install -c constraints.txt mkdocs==1.6.1 mkdocs-material==9.8.1 mkdocstrings==1.0.8 \
		mkdocstrings-python==2.0.11 griffelib==2.4.1 mkdocs-autorefs==1.4.5 pymdown-extensions==14.0 \
		mkdocs-include-markdown-plugin==7.3.2
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	$(PY) tools/results.py --check
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --site-dir build/site

# docs/RESULTS.md from the fragments and result files under docs/results/<topic>/ (tools/results.py)
results: $(STAMP)
	$(PY) tools/results.py

demo: $(STAMP)
	OMP_NUM_THREADS=1 $(VENV)/bin/torchrl-stl demo

# ruff (its rules are in pyproject.toml); `make test` runs it first
lint: $(STAMP)
	$(VENV)/bin/ruff check .

# one pytest worker per core (pytest-xdist), a test file per worker at a time (module fixtures, such as the
# Ray instance, are built once); `$(PY) -m pytest` alone runs serially
PYTEST := OMP_NUM_THREADS=1 MS_SKIP_ASSET_DOWNLOAD_PROMPT=1 $(PY) -m pytest -q -n auto --dist loadfile

test: lint docs $(STAMP) $(MS_STAMP) $(DIST_STAMP) $(EX_STAMP)
	$(PYTEST)

test-slow: $(STAMP) $(MS_STAMP) $(DIST_STAMP) $(EX_STAMP)
	$(PYTEST) -m slow

# the CUDA checks (tests/test_devices.py; each is skipped, with the reason, where there is no GPU)
test-gpu: $(STAMP) $(MS_STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -q -rs -m gpu tests/test_devices.py

bench: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) benchmarks/stl_robustness.py --json docs/results/speed/bench_stl_robustness.json

# Mutation testing of the evaluation harness (not part of `make test`; tools/mutation.toml says what is
# mutated and which tests judge it; docs/mutation.md). About 15 minutes on a quiet 2-core machine.
$(MUT_STAMP): $(STAMP)
	$(PIP) install -c constraints.txt -e ".[test,mutation]"
	touch $(MUT_STAMP)

mutation: $(MUT_STAMP)
	OMP_NUM_THREADS=1 MS_SKIP_ASSET_DOWNLOAD_PROMPT=1 $(PY) tools/mutation.py --fresh --workers 2 \
		--json build/mutation/summary.json --min-score 0.9

clean:
	rm -rf $(VENV) build *.egg-info
