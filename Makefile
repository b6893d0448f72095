# gcode-dem: `make demo` and `make test` do all set-up on a fresh machine (Python 3.11 + pip).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test check bench bench-large bench-million bench-optimize bench-memory bench-export browser screenshots fuzz clean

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
	@$(BIN)/gcode-dem export out/prusa_box.nc -o out/prusa_box.xdmf
	@$(BIN)/gcode-dem view out/prusa_box.nc -o out/prusa_box.html
	@$(BIN)/gcode-dem optimize samples/prusa_box4x10x2.4_lh0.4_abs_rect100.gcode \
	  -o out/prusa_box_opt.gcode --min-healing 0.5 --report out/prusa_box_opt.nc --quiet \
	  > out/prusa_box_opt.txt || [ $$? -eq 1 ]
	@$(BIN)/gcode-dem plot out/prusa_box_opt.nc -o out/prusa_box_opt > /dev/null
	@echo "figures: out/dataset{1,2,3}/*.png, out/prusa_box/*.png (bonds.png: bond times)"
	@echo "ParaView: out/prusa_box.xdmf; browser: out/prusa_box.html"
	@echo "optimized G-code: out/prusa_box_opt.gcode (report: out/prusa_box_opt.txt, out/prusa_box_opt/optimization.png)"

# the HTML page's test opens it in Debian's chromium: installed here when missing (root
# and apt-get needed; elsewhere that test is skipped with the reason, and fails under CI)
browser:
	@command -v chromium >/dev/null && command -v chromedriver >/dev/null || \
	  { apt-get install -y -q chromium chromium-driver >/dev/null 2>&1 || \
	    { apt-get update -q >/dev/null 2>&1 && \
	      apt-get install -y -q chromium chromium-driver >/dev/null 2>&1; }; } || \
	  echo "note: could not install chromium and chromium-driver with apt-get"

test: $(STAMP) browser
	$(BIN)/python -m pytest -n 2 --dist loadgroup

# the README's pictures (docs/images), from a fresh run of the Prusa sample
screenshots: $(STAMP) browser
	$(BIN)/python docs/screenshots.py

# what exporting costs at 10^4 to 10^6 elements (docs/viewing.md), about 10 minutes
bench-export: $(STAMP)
	$(BIN)/python bench/export_cost.py

check: $(STAMP)
	$(BIN)/ruff check gcode_dem tests bench fuzz
	$(BIN)/ruff format --check gcode_dem tests bench fuzz

bench: $(STAMP)
	$(BIN)/python bench/bench.py
	$(BIN)/python bench/sweep_bench.py

bench-large: $(STAMP)
	$(BIN)/python bench/large.py

# the million-element cases of issue 10, each stopped after 5 minutes (the target) if it has
# not finished: where it got to, its peak RSS (about 20 minutes)
bench-million: $(STAMP)
	$(BIN)/python bench/million.py

# what optimizing a 50,000-element part costs, in simulations and wall time (docs/optimize.md;
# about 40 minutes)
bench-optimize: $(STAMP)
	$(BIN)/python bench/optimize_bench.py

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
