# gcode-dem: `make demo` and `make test` do all set-up on a fresh machine (Python 3.11 + pip).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test check bench bench-large bench-memory fuzz clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	@mkdir -p out
	@for d in 1 2 3; do \
	  $(BIN)/gcode-dem rectangle --dataset $$d -o out/dataset$$d.nc || exit $$?; \
	  $(BIN)/gcode-dem plot out/dataset$$d.nc -o out/dataset$$d > /dev/null || exit $$?; \
	done
	@$(BIN)/gcode-dem simulate samples/prusa_box4x10x2.4_lh0.4_abs_rect100.gcode -o out/prusa_box.nc --quiet
	@$(BIN)/gcode-dem plot out/prusa_box.nc -o out/prusa_box > /dev/null
	@$(BIN)/gcode-dem bonds out/prusa_box.nc --weakest 5 --csv out/prusa_box_bonds.csv
	@echo "figures: out/dataset{1,2,3}/*.png, out/prusa_box/*.png (bonds.png: bond times)"

test: $(STAMP)
	$(BIN)/python -m pytest

check: $(STAMP)
	$(BIN)/ruff check gcode_dem tests bench fuzz
	$(BIN)/ruff format --check gcode_dem tests bench fuzz

bench: $(STAMP)
	$(BIN)/python bench/bench.py

bench-large: $(STAMP)
	$(BIN)/python bench/large.py

# peak RSS of reading 1-10 million-line files and of a model build (about 3 minutes)
bench-memory: $(STAMP)
	$(BIN)/python bench/memory.py

# the reader fuzzed with atheris (libFuzzer): FUZZ_ROUNDS fresh processes of FUZZ_RUNS inputs
# each (libFuzzer's own memory grows over a process; the corpus carries over), about 10
# minutes; what it finds is written to fuzz/findings/ (crash-*, timeout-*, oom-*)
FUZZ_RUNS ?= 20000
FUZZ_ROUNDS ?= 5
fuzz: $(STAMP)
	$(BIN)/python -m pip install --quiet 'atheris>=2.3'
	@mkdir -p fuzz/corpus fuzz/findings
	@for i in $$(seq $(FUZZ_ROUNDS)); do \
	  log=fuzz/findings/round$$i.log; \
	  $(BIN)/python fuzz/fuzz_reader.py fuzz/corpus -runs=$(FUZZ_RUNS) -timeout=5 \
	    -rss_limit_mb=6000 -artifact_prefix=fuzz/findings/ -print_final_stats=1 \
	    > $$log 2>&1 || { tail -40 $$log; exit 1; }; \
	  echo "round $$i: $$(grep -E '^Done' $$log)"; \
	done
