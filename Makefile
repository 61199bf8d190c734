# Every target does its own set-up on a fresh machine: a venv in the repo, the CPU torch pin first
# (a bare `torch` would pull a multi-GB CUDA build), then the project.
PY_BOOT ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DEMO_DIR ?= demo_out

.PHONY: setup demo test bench clean

$(STAMP): pyproject.toml
	$(PY_BOOT) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

# The main job end to end on a small generated nuScenes-format dataset (about 5-10 minutes on 2 CPU
# cores): generate, prep (ACPA shards), look (overlay PNG, Rerun recording), train the full LCPS model
# (tiny preset, TensorBoard curves), evaluate, export a benchmark submission with pictures and a Rerun
# recording, and score the submission files.
DEMO_PRESET ?= tiny-full
DEMO_STEPS ?= 120
demo: $(STAMP)
	rm -rf $(DEMO_DIR)
	$(VENV)/bin/lcps-prep synth --preset demo --out $(DEMO_DIR)/nuscenes
	$(VENV)/bin/lcps-prep nuscenes --root $(DEMO_DIR)/nuscenes --version v1.0-mini --split mini_train --allow-partial-split --out $(DEMO_DIR)/shards/train --workers 2
	$(VENV)/bin/lcps-prep nuscenes --root $(DEMO_DIR)/nuscenes --version v1.0-mini --split mini_val --allow-partial-split --out $(DEMO_DIR)/shards/val --workers 2
	$(VENV)/bin/lcps-prep inspect $(DEMO_DIR)/shards/train
	$(VENV)/bin/lcps-prep overlay $(DEMO_DIR)/shards/train --frame 0 --out $(DEMO_DIR)/overlay_frame0.png
	$(VENV)/bin/lcps-prep view $(DEMO_DIR)/shards/train --frame 0 --out $(DEMO_DIR)/frame0.rrd
	$(VENV)/bin/lcps-train $(DEMO_DIR)/shards/train --val $(DEMO_DIR)/shards/val --preset $(DEMO_PRESET) --max-steps $(DEMO_STEPS) --out $(DEMO_DIR)/run --tensorboard
	$(VENV)/bin/lcps-eval shards $(DEMO_DIR)/run/best.pt $(DEMO_DIR)/shards/val --out $(DEMO_DIR)/metrics_shards.json
	$(VENV)/bin/lcps-predict $(DEMO_DIR)/run/best.pt $(DEMO_DIR)/shards/val --out $(DEMO_DIR)/submission --render 2 --rrd 2
	$(VENV)/bin/lcps-eval nuscenes --root $(DEMO_DIR)/nuscenes --version v1.0-mini --eval-set mini_val --allow-partial-split --predictions $(DEMO_DIR)/submission --out $(DEMO_DIR)/metrics.json
	@echo "demo outputs in $(DEMO_DIR)/: overlay_frame0.png, frame0.rrd, run/ (tensorboard/), submission/render/*.png, submission/predictions.rrd, metrics.json"
	@echo "look: rerun $(DEMO_DIR)/frame0.rrd; tensorboard --logdir $(DEMO_DIR)/run/tensorboard; docs/notebooks/alignment.ipynb"

test: $(STAMP)
	$(PY) -m pytest -q tests

clean:
	rm -rf $(VENV) $(DEMO_DIR)
