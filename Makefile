# polyplan — every target creates the local virtualenv (.venv) on first use.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
MAP    ?= maps/fig2.yaml
OUT    ?= artifacts
PIPELINE ?= pipelines/default.yaml
STAMP  := $(VENV)/.installed

.PHONY: pipeline paper test lint bench-decompose bench-synthesize bench-simulate bench-falsify bench-refine bench-realworld bench-figures bench-pipeline bench-check bench-occupancy regen-gains validate-maps clean help

help:
	@echo "make pipeline [MAP=maps/<name>.yaml] [OUT=artifacts]  run the default pipeline on a map"
	@echo "make paper [OUT=artifacts]                            the paper's experiments -> OUT/paper/report.md"
	@echo "make test                                             run the test suite"
	@echo "make lint                                             ruff"
	@echo "make validate-maps                                    validate every map in maps/"
	@echo "make bench-decompose                                  decomposition benchmark table"
	@echo "make bench-synthesize                                 synthesis benchmark table (installs cvxpy)"
	@echo "make bench-simulate                                   simulation benchmark table"
	@echo "make bench-falsify                                    certified-but-unsafe count on 200 random maps"
	@echo "make bench-refine                                     refinement benchmark on random maps with too-deep cells"
	@echo "make bench-realworld                                  the Greek seas (GSHHG coastline): cells before/after refinement"
	@echo "make bench-figures                                    figures benchmark table (~1k, ~10k cells)"
	@echo "make bench-pipeline                                   end-to-end CLI times per stage (~1k to ~30k cells)"
	@echo "make bench-check                                      the check stage by parts on stored halls (~1k, ~6k cells)"
	@echo "make bench-occupancy                                  occupancy grids (2000 x 2000 pixels) -> polygons, against the contour call"
	@echo "make regen-gains                                      rewrite tests/regression/*/controllers.json"
	@echo "make clean                                            remove artifacts/ and .venv/"

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $@

pipeline: $(STAMP)
	$(BIN)/polyplan run $(MAP) --pipeline $(PIPELINE) --out $(OUT)

paper: $(STAMP)
	$(BIN)/polyplan paper pipelines/paper.yaml --out $(OUT)

# pytest exits 5 when it collected no test: that is a failure, never a pass.
test: $(STAMP)
	@$(BIN)/python -m pytest; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "error: pytest collected no tests" >&2; exit 1; fi; exit $$rc

lint: $(STAMP)
	$(BIN)/ruff check polyplan tests benchmarks

validate-maps: $(STAMP)
	@for m in maps/*.yaml; do $(BIN)/polyplan validate $$m || exit 2; done

bench-occupancy: $(STAMP)
	$(BIN)/python benchmarks/occupancy.py

bench-decompose: $(STAMP)
	$(BIN)/python benchmarks/decompose.py

bench-synthesize: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[bench]'
	$(BIN)/python benchmarks/synthesize.py

bench-simulate: $(STAMP)
	$(BIN)/python benchmarks/simulate.py

bench-falsify: $(STAMP)
	$(BIN)/python benchmarks/falsify.py

bench-refine: $(STAMP)
	$(BIN)/python benchmarks/refine.py

bench-realworld: $(STAMP)
	$(BIN)/python benchmarks/realworld.py

bench-figures: $(STAMP)
	$(BIN)/python benchmarks/figures.py

bench-pipeline: $(STAMP)
	$(BIN)/python benchmarks/pipeline.py

bench-check: $(STAMP)
	$(BIN)/python benchmarks/check.py

# Only when a change is meant to change the stored gains; say why in the commit.
regen-gains: $(STAMP)
	$(BIN)/python -m polyplan.regression regen

clean:
	rm -rf $(OUT) $(VENV)
