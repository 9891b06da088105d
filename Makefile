# mapweave — set-up, tests, benchmarks.  `make demo` and `make test` do all the set-up.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: install install-ouster demo test test-quick test-matrix test-deps bench lint format clean constraints models-lidar models-imageseg models-detector

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e ".[dev,learn,cluster]"
	$(MAKE) --no-print-directory install-ouster
	touch $(STAMP)

install: $(STAMP)  ## create ./.venv and install mapweave with its dev, learn and cluster extras (pinned; learn = torch CPU, so the fine-tune tests run; cluster = zenoh + dask, the live and dask tests)

install-ouster:  ## ouster-sdk for Ouster packet bags, --no-deps: its declared rosbags==0.9.23 / click<8.1.8 would downgrade ours, and its packet decoding needs only numpy + rosbags (docs/ouster.md)
	$(BIN)/pip install --quiet --no-deps -c constraints.txt ouster-sdk

demo: $(STAMP)  ## run the main job on the embedded default scenario
	$(BIN)/mapweave demo

test-deps:  ## system packages for the browser tests (Debian chromium; needs root + apt)
	bash scripts/install-test-deps.sh

test: $(STAMP)  ## the whole test suite
	$(BIN)/python -m pytest -n 2 $(PYTEST_ARGS)

test-quick: $(STAMP)  ## the suite without slow end-to-end tests
	$(BIN)/python -m pytest -n 2 -m "not slow" $(PYTEST_ARGS)

test-matrix: $(STAMP)  ## the mission tests under 1/2 threads x OPENBLAS_CORETYPE unset/Haswell
	bash scripts/test-matrix.sh $(PYTEST_ARGS)

bench: $(STAMP)  ## every benchmark, side by side with its reference system
	$(BIN)/pip install --quiet -c constraints.txt -e ".[dev,learn,cluster,peers]"
	$(BIN)/pip install --quiet --no-deps -c constraints.txt rko-lio  # declares typer<0.28; its LIO class needs numpy only
	$(BIN)/python -m bench

lint: $(STAMP)  ## ruff, the import-layer contracts (pyproject [tool.importlinter]) and their figures
	$(BIN)/ruff check src tests bench scripts
	$(BIN)/ruff format --check src tests bench scripts
	$(BIN)/lint-imports --no-cache
	$(BIN)/python scripts/arch_stats.py

format: $(STAMP)
	$(BIN)/ruff check --fix src tests bench scripts
	$(BIN)/ruff format src tests bench scripts

# The shipped LiDAR segmenters: simulator scans of seeds 1-5 (train-seg-data, kept once
# written), validated on seed 5's sequences 12-14.
SEG_VAL := --val 12 --val 13 --val 14
models-lidar: $(STAMP)  ## retrain the shipped LiDAR segmenters (needs torch: the learn extra)
	test -f runs/segdata/garage/mapweave_simdata.json || \
		$(BIN)/mapweave train-seg-data garage runs/segdata/garage --overwrite
	$(BIN)/mapweave train-seg runs/segdata/garage --out src/mapweave/models/garage_rangenet.onnx \
		--epochs 10 $(SEG_VAL)
	test -f runs/segdata/urban/mapweave_simdata.json || \
		$(BIN)/mapweave train-seg-data urban-canyon runs/segdata/urban --overwrite
	$(BIN)/mapweave train-seg runs/segdata/urban --out src/mapweave/models/urban_rangenet.onnx \
		--epochs 12 $(SEG_VAL)
	$(BIN)/python scripts/make_lidar_models.py hdl64 os1-64 mid360 --work runs/segdata

models-imageseg: $(STAMP)  ## retrain the shipped camera image segmenters (learn extra)
	$(BIN)/mapweave train-imageseg --work runs/imagesegdata

models-detector: $(STAMP)  ## retrain the shipped object detector (learn extra)
	$(BIN)/mapweave train-detector --work runs/detdata

constraints:  ## re-pin constraints.txt from the current venv (after a tested upgrade)
	$(BIN)/pip freeze --exclude-editable | grep -v '^-e' > constraints.txt

clean:
	rm -rf $(VENV) build dist src/*.egg-info .pytest_cache .ruff_cache
