# Every target depends on the setup stamp, so each works as the first command on a fresh clone.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.stamp-$(shell cat pyproject.toml | sha1sum | cut -c1-12)
OUT ?= data/default
CONFIG ?= configs/default.yaml
RUN ?= runs/cpu-tiny

.PHONY: setup dataset validate test test-fast bench debug-scene stats preview check-fixtures train eval fitness clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev,bench,model,cluster,export,view,sensor]'
	rm -f $(VENV)/.stamp-* && touch $@

dataset: $(STAMP)
	$(BIN)/datagen generate --config $(CONFIG) --out $(OUT)

validate: $(STAMP)
	$(BIN)/datagen validate $(OUT) --deep

test: $(STAMP)
	bash scripts/ensure-system-packages.sh
	$(BIN)/python -m pytest -q -n 2 --dist loadfile --durations=25 tests

# the edit loop: every test but the heavy end-to-end ones (make test runs all)
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not heavy" tests

bench: $(STAMP)
	$(BIN)/python -m benchmarks

debug-scene: $(STAMP)
	$(BIN)/datagen debug-scene --config $(CONFIG) --split $(or $(SPLIT),trainval) --index $(or $(INDEX),0) --out $(or $(DEBUG_OUT),debug)

stats: $(STAMP)
	$(BIN)/datagen stats $(OUT) --out $(or $(STATS_OUT),$(OUT)/report)

preview: $(STAMP)
	$(BIN)/datagen assets preview --config $(CONFIG) --out $(or $(PREVIEW_OUT),preview.png)

check-fixtures: $(STAMP)
	$(BIN)/python scripts/check_fixtures.py

# the detector and the foreground segmentation model (the config's segment section), and the
# paper's Ours-BG: a detector trained on the whole cloud (data.mask=none)
train: $(STAMP)
	$(BIN)/refmodel train --config configs/model/cpu-tiny.yaml --data $(OUT) --out $(RUN) $(TRAIN_ARGS)
	$(BIN)/refmodel train-seg --config configs/model/cpu-tiny.yaml --data $(OUT) --out $(RUN)/seg $(TRAIN_ARGS)
	$(BIN)/refmodel train --config configs/model/cpu-tiny.yaml --data $(OUT) --out $(RUN)/bg data.mask=none $(TRAIN_ARGS)

# the test split with each mask source: predicted ('Ours'), none (the masked model without its
# mask, an extra), gt (the upper bound); then Ours-BG, the model trained and tested without a mask
eval: $(STAMP)
	for m in predicted none gt; do \
	  $(BIN)/refmodel predict --checkpoint $(RUN)/checkpoint.pt --data $(OUT) --split test --mask $$m \
	    --out $(RUN)/pred-$$m $(EVAL_ARGS) && \
	  $(BIN)/refmodel eval --data $(OUT) --pred $(RUN)/pred-$$m --split test --out $(RUN)/eval-$$m \
	    --name "cpu-tiny, $$m" || exit 1; \
	done
	$(BIN)/refmodel predict --checkpoint $(RUN)/bg/checkpoint.pt --data $(OUT) --split test --mask none \
	  --out $(RUN)/pred-bg $(EVAL_ARGS)
	$(BIN)/refmodel eval --data $(OUT) --pred $(RUN)/pred-bg --split test --out $(RUN)/eval-bg --name "cpu-tiny Ours-BG"

# consumer fitness (docs/FITNESS.md): generate configs/fitness.yaml, train cpu-small on 30 / 120 / 480 stratified
# frames (a second seed and an Ours-BG model of the largest) in two lanes, score every model on unseen test models,
# val and its own frames, the largest also on the real models; 1 h 36 min on 2 cores with its frames beside other work (estimated 1.7 h), under
# --budget-hours (2.5, a plan over it is refused before it starts), resumable;
# FITNESS_ARGS=--status: where a run stands, from its files;
# FITNESS_ARGS="--segment-only --seeds 3": the segmentation models alone, about 45 minutes with the frames
fitness: $(STAMP)
	$(BIN)/python scripts/fitness.py --work $(or $(FITNESS_WORK),runs/fitness) --report $(or $(FITNESS_REPORT),docs) $(FITNESS_ARGS)

clean:
	rm -rf $(VENV) data debug preview.png runs
