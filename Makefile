# moldsim: `make demo` and `make test` do all set-up on a fresh Debian/Ubuntu machine.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.moldsim-installed
DEMO   ?= data/demo

.PHONY: setup demo test test-all bench clean help

help:
	@echo "make demo   - set up, generate the default scenario, preview it, score the refiners, detect (shipped detector) + score"
	@echo "make test   - set up and run the tests (fast set; 'make test-all' includes the slow ones);"
	@echo "              render tests fail without the LLVM renderer unless MOLDSIM_SKIP_RENDER=1"
	@echo "make bench  - run the benchmarks in benchmarks/"

setup: $(STAMP)
	@./scripts/ensure_llvm.sh

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "moldsim needs Python >= 3.11 (set PYTHON=python3.11)")'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[render,torch,test,ray]'
	@touch $@

demo: setup
	$(BIN)/moldsim generate scenes/default.yaml --count 6 --seed 0 --workers 1 --out $(DEMO) --resume
	$(BIN)/moldsim preview scenes/default.yaml --index 0 --seed 0 --spp 16 --scale 0.5 --out $(DEMO)/preview.png
	$(BIN)/moldsim score $(DEMO) --image dolp --image s0 --method model --method hough --out $(DEMO)-score --no-progress --workers 2
	$(BIN)/moldsim score $(DEMO) --image mosaic --method model --out $(DEMO)-score-mosaic --no-progress --workers 2
	$(BIN)/moldsim detect $(DEMO)/samples/* --out $(DEMO)/detections.json
	$(BIN)/moldsim score $(DEMO) $(DEMO)/detections.json --out $(DEMO)-detect-score --no-progress
	@echo
	@echo "Dataset:     $(DEMO)/  (annotations: $(DEMO)/annotations.json, manifest: $(DEMO)/manifest.json)"
	@echo "Preview:     $(DEMO)/preview.png"
	@echo "Refiners:    $(DEMO)-score/report.html  (the refiners on the ground-truth boxes; summary.json beside it)"
	@echo "Raw mosaic:  $(DEMO)-score-mosaic/report.html  (the relief fit on the raw mosaic's own pixels, the same boxes)"
	@echo "Detections:  $(DEMO)/detections.json  (the shipped fast detector + the relief fit on the raw mosaic, with each sample's view)"
	@echo "Detector:    $(DEMO)-detect-score/report.html  (detect -> refine -> score)"

test: setup
	$(BIN)/python -m pytest -q

test-all: setup
	$(BIN)/python -m pytest -q -m ''

bench: setup
	$(BIN)/python benchmarks/bench_pipeline.py

clean:
	rm -rf $(VENV) $(DEMO) $(DEMO)-score $(DEMO)-score-mosaic $(DEMO)-detect-score .pytest_cache
