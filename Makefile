# qseg: the pipeline's stages as make targets.  `make help` lists them.
PYTHON ?= python
PIP ?= $(PYTHON) -m pip

# Inputs and outputs of each stage (override on the command line: make labels KITTI_ROOT=/data/kitti)
SYNTH_ROOT ?= data/synth
SYNTH_FRAMES ?= 200
SYNTH_SIZE ?= 640x192
KITTI_ROOT ?= $(SYNTH_ROOT)
STEREONET_DIR ?= runs/stereonet
STEREONET_CKPT ?= $(STEREONET_DIR)/stereonet.pt
STEREONET_ARGS ?=
DEPTH ?= stereonet
OUT ?= data/shards
LABELS_ARGS ?=
SHARDS ?= $(OUT)
ARCH ?= sparse
ENCODER ?= resnet18
TRAIN_OUT ?= runs/train-$(ARCH)-$(ENCODER)
TRAIN_ARGS ?=

.PHONY: help install test test-fast synth stereonet labels train demo bench clean-demo

help:
	@echo "make install                 install torch (CPU wheel if none yet) and qseg in editable mode"
	@echo "make test                    run the test suite (the README's test command)"
	@echo "make synth                   render synthetic KITTI-format scenes into SYNTH_ROOT"
	@echo "make stereonet               train the self-supervised stereo network -> STEREONET_CKPT"
	@echo "make labels KITTI_ROOT=.. OUT=.. DEPTH=stereonet|sgbm|gt   write per-level HDF5 shards"
	@echo "make train SHARDS=.. ARCH=sparse|dense ENCODER=resnet18|resnet50   train the quadtree network"
	@echo "make demo                    the whole method end to end on synthetic scenes -> demo_out/REPORT.md"
	@echo "make bench                   run every benchmark in benchmarks/"

install:
	@$(PYTHON) -c "import torch" 2>/dev/null || $(PIP) install torch==2.13.0
	$(PIP) install -e '.[dev]'

test:
	$(PYTHON) -m pytest -q

test-fast:
	$(PYTHON) -m pytest -q -m "not slow"

synth:
	qseg-pipeline synth $(SYNTH_ROOT) --frames $(SYNTH_FRAMES) --size $(SYNTH_SIZE) --layout raw --seed 0

$(STEREONET_CKPT):
	@test -d $(KITTI_ROOT) || $(MAKE) synth
	qseg-pipeline manifest $(KITTI_ROOT) -o $(STEREONET_DIR)/manifest.csv
	qseg-pipeline stereonet train $(STEREONET_DIR)/manifest.csv --out $(STEREONET_DIR) $(STEREONET_ARGS)

stereonet: $(STEREONET_CKPT)

labels:
	@test -d $(KITTI_ROOT) || (test "$(KITTI_ROOT)" = "$(SYNTH_ROOT)" && $(MAKE) synth) || (echo "KITTI_ROOT $(KITTI_ROOT) does not exist" >&2; exit 2)
	@if [ "$(DEPTH)" = "stereonet" ]; then $(MAKE) --no-print-directory $(STEREONET_CKPT); fi
	qseg-pipeline labels $(KITTI_ROOT) --out $(OUT) --depth $(DEPTH) \
		$(if $(filter stereonet,$(DEPTH)),--checkpoint $(STEREONET_CKPT)) $(LABELS_ARGS)

train:
	qseg-train fit --set data.shards=$(SHARDS) --set model.arch=$(ARCH) --set model.encoder=$(ENCODER) \
		--out $(TRAIN_OUT) $(TRAIN_ARGS)

demo:
	$(PYTHON) -m pipeline.demo --out demo_out

bench:
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PYTHON) $$b || exit 1; done
