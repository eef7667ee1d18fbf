# qseg: the pipeline's stages as make targets.  `make help` lists them.
# python where there is one, else python3 (systems that ship only python3)
PYTHON ?= $(shell command -v python >/dev/null 2>&1 && echo python || echo python3)
PIP ?= $(PYTHON) -m pip

# Inputs and outputs of each stage (override on the command line: make labels KITTI_ROOT=/data/kitti)
SYNTH_ROOT ?= data/synth
SYNTH_FRAMES ?= 200
SYNTH_SIZE ?= 640x192
KITTI_ROOT ?= $(SYNTH_ROOT)
STEREONET_DIR ?= runs/stereonet
STEREONET_CKPT ?= $(STEREONET_DIR)/stereonet.pt
# A step budget (the same checkpoint on any machine); --minutes N adds an optional wall-clock cap.
STEREONET_ARGS ?= --steps 300
DEPTH ?= fused
OUT ?= data/shards
LABELS_ARGS ?=
SHARDS ?= $(OUT)
ARCH ?= sparse
ENCODER ?= resnet18
TRAIN_OUT ?= runs/train-$(ARCH)-$(ENCODER)
TRAIN_ARGS ?=

# The default KITTI_ROOT is rendered on first use; any other root must exist.  Quoted: a root's path
# may hold spaces ("/data/my kitti"); so is every use of KITTI_ROOT in a recipe.
NEED_ROOT = @test -d "$(KITTI_ROOT)" || (test "$(KITTI_ROOT)" = "$(SYNTH_ROOT)" && $(MAKE) --no-print-directory synth) \
	|| (echo "KITTI_ROOT $(KITTI_ROOT) does not exist" >&2; exit 2)

.PHONY: help install test test-fast synth stereonet stereonet-real stereonet-ship adapt labels train demo bench clean-demo

help:
	@echo "make install                 install torch (CPU wheel if none yet) and qseg in editable mode"
	@echo "make test                    run the test suite (the README's test command)"
	@echo "make synth                   render synthetic KITTI-format scenes into SYNTH_ROOT"
	@echo "make stereonet               train the self-supervised stereo network -> STEREONET_CKPT"
	@echo "make stereonet-real          adapt the stereo network to REAL_ROOT's own pairs (no labels), score it"
	@echo "make stereonet-ship          build the shipped stereo checkpoint (synthetic + 20 real odometry pairs)"
	@echo "make labels KITTI_ROOT=.. OUT=.. DEPTH=fused|stereonet|sgbm|gt [ADAPT_STEPS=100]   write per-level HDF5 shards"
	@echo "make adapt KITTI_ROOT=.. OUT=..   only the adaptation of make labels -> OUT-stereonet-adapt/stereonet.pt"
	@echo "make train SHARDS=.. ARCH=sparse|dense|dense-lite ENCODER=resnet18|resnet50   train the network"
	@echo "make demo                    the whole method end to end on synthetic scenes -> demo_out/REPORT.md"
	@echo "make kitti-demo              label real KITTI pairs, train, score on the six GT frames -> kitti_out/REPORT.md"
	@echo "make bench                   run every benchmark in benchmarks/"

install:
	@$(PYTHON) -c "import torch" 2>/dev/null || $(PIP) install torch==2.13.0
	$(PIP) install -e '.[dev]'

# One OpenMP thread per test process: the tests' tensors are small, and on a 2-core machine torch's
# default of one thread per core is several times slower under any other load.
test:
	OMP_NUM_THREADS=1 $(PYTHON) -m pytest -q

test-fast:
	OMP_NUM_THREADS=1 $(PYTHON) -m pytest -q -m "not slow"

synth:
	qseg-pipeline synth $(SYNTH_ROOT) --frames $(SYNTH_FRAMES) --size $(SYNTH_SIZE) --layout raw --seed 0

$(STEREONET_CKPT):
	$(NEED_ROOT)
	qseg-pipeline manifest "$(KITTI_ROOT)" -o $(STEREONET_DIR)/manifest.csv
	qseg-pipeline stereonet train $(STEREONET_DIR)/manifest.csv --out $(STEREONET_DIR) $(STEREONET_ARGS) \
		$(if $(wildcard $(STEREONET_DIR)/last.pt),--resume)

stereonet: $(STEREONET_CKPT)

# make stereonet-real: the stereo network learns a real domain from its own unlabelled pairs
# (SGBM's left-right consistent matches as proxy targets + photometric terms), then is scored
# against SGBM on the real GT frames in ../shared/realdata, which it never trains on.
REAL_ROOT ?= ../shared/realdata/kitti-odometry00-ChenJiahao-SLAM-Demo
REAL_DIR ?= runs/stereonet-real
REAL_STEREONET_ARGS ?= --supervision sgbm --steps 300 --crop 512x160 --batch-size 2 --lr 2e-3 --threads 1
REAL_BENCH_ARGS ?= --reps 0 --threads 1

$(REAL_DIR)/stereonet.pt:
	@test -d $(REAL_ROOT) || (echo "REAL_ROOT $(REAL_ROOT) does not exist" >&2; exit 2)
	qseg-pipeline manifest $(REAL_ROOT) -o $(REAL_DIR)/manifest.csv
	qseg-pipeline stereonet train $(REAL_DIR)/manifest.csv --out $(REAL_DIR) --split all $(REAL_STEREONET_ARGS) \
		$(if $(wildcard $(REAL_DIR)/last.pt),--resume)

stereonet-real: $(REAL_DIR)/stereonet.pt
	$(PYTHON) benchmarks/bench_stereonet.py --checkpoint $(REAL_DIR)/stereonet.pt --out $(REAL_DIR)/bench.json $(REAL_BENCH_ARGS)

# make stereonet-ship: the stereo checkpoint that ships in the repository (SHIPPED_CKPT), the default
# --checkpoint of --depth stereonet|fused.  Five stages, step budgets only, bit-reproducible weights:
#  1. synthetic scenes at KITTI's size with exact GT (supervised: the matcher learns what a match is);
#  2. the 20 real odometry pairs of REAL_ROOT without labels (SGBM proxies + photometric terms),
#     starting from stage 1;
#  3, 4, 5. the same pairs again, each a warm restart of the previous stage's weights (lr back up to
#     SHIP_RESTART_ARGS' rate, dropped x10 at 80 %): 2,000, 2,000 and 3,000 steps, seeds 0, 1 and 2 (new crops).
# The real GT frames in ../shared/realdata only score it (docs/BENCHMARKS.md).
SHIP_DIR ?= runs/stereonet-ship
SHIPPED_CKPT ?= pipeline/weights/stereonet-kitti.pt
SHIP_SYNTH_FRAMES ?= 40
SHIP_SYNTH_ARGS ?= --supervision gt --steps 80 --crop 320x160 --batch-size 2 --lr 2e-3 --threads 1 --workers 1
SHIP_REAL_ARGS ?= --supervision sgbm --steps 3000 --crop 512x160 --batch-size 2 --lr 2e-3 --threads 1 --workers 1
SHIP_RESTART_ARGS ?= --supervision sgbm --crop 512x160 --batch-size 2 --lr 1e-3 --threads 1 --workers 1

$(SHIP_DIR)/synth/stereonet.pt:
	@test -f $(SHIP_DIR)/scenes/.complete || (qseg-pipeline synth $(SHIP_DIR)/scenes --frames $(SHIP_SYNTH_FRAMES) \
		--size 1242x375 --seed 7 --overwrite && touch $(SHIP_DIR)/scenes/.complete)
	qseg-pipeline manifest $(SHIP_DIR)/scenes -o $(SHIP_DIR)/synth/manifest.csv
	qseg-pipeline stereonet train $(SHIP_DIR)/synth/manifest.csv --out $(SHIP_DIR)/synth --split all $(SHIP_SYNTH_ARGS) \
		$(if $(wildcard $(SHIP_DIR)/synth/last.pt),--resume)

$(SHIP_DIR)/real/stereonet.pt: $(SHIP_DIR)/synth/stereonet.pt
	@test -d $(REAL_ROOT) || (echo "REAL_ROOT $(REAL_ROOT) does not exist" >&2; exit 2)
	qseg-pipeline manifest $(REAL_ROOT) -o $(SHIP_DIR)/real/manifest.csv
	qseg-pipeline stereonet train $(SHIP_DIR)/real/manifest.csv --out $(SHIP_DIR)/real --split all $(SHIP_REAL_ARGS) \
		$(if $(wildcard $(SHIP_DIR)/real/last.pt),--resume,--init $(SHIP_DIR)/synth/stereonet.pt)

# stage N+1 restarts from stage N: $(call ship_restart,OUT,INIT,SEED,STEPS)
ship_restart = qseg-pipeline stereonet train $(SHIP_DIR)/real/manifest.csv --out $(1) --split all $(SHIP_RESTART_ARGS) \
	--steps $(4) --seed $(3) --proxy-cache $(SHIP_DIR)/real/proxy-cache $(if $(wildcard $(1)/last.pt),--resume,--init $(2))

$(SHIP_DIR)/stage3/stereonet.pt: $(SHIP_DIR)/real/stereonet.pt
	$(call ship_restart,$(SHIP_DIR)/stage3,$<,0,2000)

$(SHIP_DIR)/stage4/stereonet.pt: $(SHIP_DIR)/stage3/stereonet.pt
	$(call ship_restart,$(SHIP_DIR)/stage4,$<,1,2000)

$(SHIP_DIR)/stage5/stereonet.pt: $(SHIP_DIR)/stage4/stereonet.pt
	$(call ship_restart,$(SHIP_DIR)/stage5,$<,2,3000)

stereonet-ship: $(SHIP_DIR)/stage5/stereonet.pt
	qseg-pipeline stereonet export $< $(SHIPPED_CKPT)
	$(PYTHON) -m pipeline.depth.shipped  # records the shipped file's sha256 (pipeline/weights/stereonet-kitti.json)
	$(PYTHON) benchmarks/bench_stereonet.py --checkpoint $(SHIPPED_CKPT) --out $(SHIP_DIR)/bench.json $(REAL_BENCH_ARGS)

# make labels: DEPTH=fused (the default) or stereonet first adapts the shipped network to KITTI_ROOT's
# own pairs without labels (SGBM proxies) for ADAPT_STEPS steps (0: use SHIPPED_CKPT as it is), into
# ADAPT_DIR; CHECKPOINT=FILE uses that stereonet checkpoint instead.  DEPTH=sgbm|gt need no network.
ADAPT_STEPS ?= 100
ADAPT_DIR ?= $(OUT)-stereonet-adapt
ADAPT_ARGS ?= --supervision sgbm --crop 512x160 --batch-size 2 --lr 2e-4 --threads 1 --workers 1
CHECKPOINT ?=
# Frames whose depth confidence (no GT) is below this are listed in failures.csv and left out
# (pipeline/labelling/run.py KITTI_MIN_CONFIDENCE, kept equal by tests/test_make_labels.py; 0 keeps every
# frame, as `qseg-pipeline labels` does).  Every stereo backend filters by default: SGBM's confidence,
# without network terms, ranked real frames poorly (Spearman 0.61) until its fill_consistency term (0.80,
# docs/BENCHMARKS.md; 5/5 untouched GT frames kept, 2/2 copies over 40 % D1-all dropped); DEPTH=gt keeps all.
MIN_CONFIDENCE ?= $(if $(filter gt,$(DEPTH)),0,0.59)
NEEDS_NET = $(filter stereonet fused,$(DEPTH))
ADAPTING = $(if $(NEEDS_NET),$(if $(CHECKPOINT),,$(filter-out 0,$(ADAPT_STEPS))))
LABEL_CKPT = $(if $(CHECKPOINT),$(CHECKPOINT),$(if $(ADAPTING),$(ADAPT_DIR)/stereonet.pt,$(SHIPPED_CKPT)))

$(ADAPT_DIR)/stereonet.pt:
	$(NEED_ROOT)
	qseg-pipeline manifest "$(KITTI_ROOT)" -o $(ADAPT_DIR)/manifest.csv
	qseg-pipeline stereonet train $(ADAPT_DIR)/manifest.csv --out $(ADAPT_DIR) --split all --steps $(ADAPT_STEPS) \
		$(ADAPT_ARGS) $(if $(wildcard $(ADAPT_DIR)/last.pt),--resume,--init $(SHIPPED_CKPT))

# make adapt: the adaptation step of `make labels` alone (the checkpoint a split run labels with, README
# "Scaling out").
adapt: $(ADAPT_DIR)/stereonet.pt

# Before adapting (minutes), `labels --check-only` checks MIN_CONFIDENCE, LABELS_ARGS and OUT (seconds).
labels:
	$(NEED_ROOT)
	$(if $(ADAPTING),qseg-pipeline labels "$(KITTI_ROOT)" --out $(OUT) --depth $(DEPTH) \
		--min-confidence $(MIN_CONFIDENCE) $(LABELS_ARGS) --check-only)
	$(if $(ADAPTING),$(MAKE) --no-print-directory $(ADAPT_DIR)/stereonet.pt)
	qseg-pipeline labels "$(KITTI_ROOT)" --out $(OUT) --depth $(DEPTH) --min-confidence $(MIN_CONFIDENCE) \
		$(if $(NEEDS_NET),--checkpoint $(LABEL_CKPT)) $(LABELS_ARGS)

train:
	qseg-train fit --set data.shards=$(SHARDS) --set model.arch=$(ARCH) --set model.encoder=$(ENCODER) \
		--out $(TRAIN_OUT) $(TRAIN_ARGS)

# bench_scale.py needs a big root: python benchmarks/bench_scale.py ROOT (docs/BENCHMARKS.md "Cost at scale")
bench:
	@for b in $(filter-out benchmarks/bench_scale.py,$(wildcard benchmarks/bench_*.py)); do echo "== $$b"; $(PYTHON) $$b || exit 1; done

# ---------------------------------------------------------------------------------------------
# make demo: the whole method on synthetic scenes.  Every step is a file target, so a rerun
# skips what is already there and an interrupted run resumes.  Sizes and budgets are variables
# (the test suite runs this at a tiny size).
DEMO_OUT ?= demo_out
DEMO_FRAMES ?= 240
DEMO_DRIVES ?= 12
DEMO_SIZE ?= 640x192
# Budgets sized so the whole demo fits in 20 minutes on an idle 2-core CPU (README, "See it work"):
# 150 stereo steps of 2 pairs (1.7 s a step; 4 pairs took 3.3 s a step for a 0.6-point better D1-all)
# and 60 steps of each quadtree network (dense: 5 s a step).
DEMO_STEREONET_ARGS ?= --steps 150 --batch-size 2 --threads 2
DEMO_TRAIN_STEPS ?= 60
DEMO_TRAIN_ARGS ?= --set data.batch_size=2 --set data.num_workers=1
DEMO_EVAL_ARGS ?=
# fail: `make demo` exits 1 when a quality gate fails (REPORT.md is still written, with a warning
# block on top); warn: only the warning block (pipeline/report/quality_gates.py holds the thresholds).
DEMO_GATES ?= fail
D := $(DEMO_OUT)
DEMO_TRAIN = $(MAKE) --no-print-directory train SHARDS=$(D)/shards-stereonet ENCODER=resnet18 \
	TRAIN_ARGS="--set run.max_steps=$(DEMO_TRAIN_STEPS) --no-progress $(DEMO_TRAIN_ARGS) $(if $(wildcard $(D)/train-$(1)/last.pt),--resume)" \
	ARCH=$(1) TRAIN_OUT=$(D)/train-$(1)

.PHONY: demo
demo: $(D)/REPORT.md $(D)/quality-gates.json

$(D)/scenes/.complete:
	qseg-pipeline synth $(D)/scenes --frames $(DEMO_FRAMES) --drives $(DEMO_DRIVES) --size $(DEMO_SIZE) --seed 0 --overwrite
	touch $@

$(D)/stereonet/.complete: $(D)/scenes/.complete
	$(MAKE) --no-print-directory stereonet KITTI_ROOT=$(D)/scenes STEREONET_DIR=$(D)/stereonet \
		STEREONET_ARGS="$(DEMO_STEREONET_ARGS)"
	touch $@

$(D)/stereonet-eval.json: $(D)/stereonet/.complete
	qseg-pipeline stereonet eval $(D)/stereonet/manifest.csv --backend stereonet --checkpoint $(D)/stereonet/stereonet.pt \
		--split test --json --no-progress > $@.tmp && mv $@.tmp $@
	qseg-pipeline stereonet eval $(D)/stereonet/manifest.csv --backend sgbm \
		--split test --json --no-progress > $(D)/sgbm-eval.json.tmp && mv $(D)/sgbm-eval.json.tmp $(D)/sgbm-eval.json

$(D)/shards-stereonet/index.json: $(D)/stereonet/.complete
	$(MAKE) --no-print-directory labels KITTI_ROOT=$(D)/scenes OUT=$(D)/shards-stereonet DEPTH=stereonet \
		CHECKPOINT=$(D)/stereonet/stereonet.pt MIN_CONFIDENCE=0 LABELS_ARGS="--frames-per-shard 64 --no-progress"

$(D)/shards-gt/index.json: $(D)/scenes/.complete
	$(MAKE) --no-print-directory labels KITTI_ROOT=$(D)/scenes OUT=$(D)/shards-gt DEPTH=gt MIN_CONFIDENCE=0 \
		LABELS_ARGS="--frames-per-shard 64 --no-progress"

$(D)/stats.json: $(D)/shards-stereonet/index.json $(D)/shards-gt/index.json
	qseg-pipeline verify $(D)/shards-stereonet $(D)/shards-gt
	qseg-pipeline stats $(D)/shards-stereonet --by split --plot $(D)/stats.png > $(D)/stats.md
	qseg-pipeline stats $(D)/shards-stereonet --json > $@.tmp && mv $@.tmp $@

$(D)/label-noise.json: $(D)/shards-stereonet/index.json $(D)/shards-gt/index.json
	qseg-pipeline compare $(D)/shards-stereonet $(D)/shards-gt --json > $@.tmp && mv $@.tmp $@

$(D)/train-sparse/summary.json: $(D)/shards-stereonet/index.json
	$(call DEMO_TRAIN,sparse)

$(D)/train-dense/summary.json: $(D)/shards-stereonet/index.json
	$(call DEMO_TRAIN,dense)

# eval-<arch>.json: against the stereonet reference (as in the paper); -gt: against exact labels.
$(D)/eval-%.json: $(D)/train-%/summary.json
	qseg-train eval $(D)/train-$*/last.pt --shards $(D)/shards-stereonet --json $(DEMO_EVAL_ARGS) > $@.tmp && mv $@.tmp $@
	qseg-train eval $(D)/train-$*/last.pt --shards $(D)/shards-stereonet --structure oracle --json $(DEMO_EVAL_ARGS) \
		> $(D)/eval-$*-oracle.json.tmp && mv $(D)/eval-$*-oracle.json.tmp $(D)/eval-$*-oracle.json
	qseg-train eval $(D)/train-$*/last.pt --shards $(D)/shards-gt --json $(DEMO_EVAL_ARGS) \
		> $(D)/eval-$*-gt.json.tmp && mv $(D)/eval-$*-gt.json.tmp $(D)/eval-$*-gt.json

$(D)/figures/.complete: $(D)/eval-sparse.json $(D)/eval-dense.json
	$(PYTHON) -m train.demo_report figures $(D)
	touch $@

$(D)/REPORT.md: $(D)/stereonet-eval.json $(D)/stats.json $(D)/label-noise.json \
		$(D)/eval-sparse.json $(D)/eval-dense.json $(D)/figures/.complete
	$(PYTHON) -m train.demo_report report $(D)

# Written only when the gates pass (or DEMO_GATES=warn), so a failed check runs again next time.
$(D)/quality-gates.json: $(D)/REPORT.md
	$(PYTHON) -m pipeline.report.demo_gates $(D) --on-failure $(DEMO_GATES)

clean-demo:
	rm -rf $(D)

# ---------------------------------------------------------------------------------------------
# make kitti-demo: the network on real images (README "The network on real images").  The unlabelled
# real pairs (the raw drive, the 20 odometry pairs) are labelled by the headline path (DEPTH=fused, the
# shipped stereo network adapted to the raw drive's own pairs, ADAPT_STEPS steps), the six GT frames
# twice (that same path, and --depth gt: the reference); the sparse and dense ResNet-18 quadtree
# networks and dense-lite train on the unlabelled pairs' labels only (the raw drive's last
# KITTI_DEMO_VAL_FRAMES frames are the validation split; the GT frames never train or tune anything),
# then everything is scored on the GT frames -> KITTI_DEMO_OUT/REPORT.md.  File targets: a rerun resumes.
# The default budget (KITTI_DEMO_SIZE, KITTI_DEMO_STEPS) is sized for 90 minutes on a 2-core CPU.
KITTI_DEMO_OUT ?= kitti_out
KITTI_DEMO_SIZE ?= 640x192
KITTI_DEMO_STEPS ?= 300
# Torch threads of each training / scoring process, and labelling worker processes.
KITTI_DEMO_THREADS ?= 1
KITTI_DEMO_WORKERS ?= 2
KITTI_DEMO_VAL_FRAMES ?= 20
KITTI_DEMO_ADAPT_STEPS ?= $(ADAPT_STEPS)
# Training for real images (train/fit_config.py): horizontal flip 0.5 and photometric jitter 0.2 (the
# defaults), a zoom of up to 10 % with a random crop (data.scale_jitter), and inverse-square-root class
# weights from the training labels (optim.class_balance=0.5, so close is not ignored).  Fixed before
# any run, not tuned on the GT frames; the validation split (the raw drive's last frames) checks them.
KITTI_DEMO_TRAIN_ARGS ?= --set data.batch_size=2 --set data.num_workers=0 --set data.scale_jitter=0.1 \
	--set optim.class_balance=0.5 --set run.checkpoint_every=50
KITTI_DEMO_EVAL_ARGS ?=
REAL_DATA ?= ../shared/realdata
KD_RAW := $(REAL_DATA)/kitti-raw-2011_09_26_drive_0001-SOFT
KD_ODOM := $(REAL_DATA)/kitti-odometry00-ChenJiahao-SLAM-Demo
# The roots holding the six GT frames (benchmarks/real_frames.py KITTI_FRAMES), one shard dir each.
KD_GT_ROOTS ?= kitti2015-000000-000001-PracticalDeepStereo kitti2015-000002-SegStereo \
	kitti2015-huyaoyu-Tutorial2020_Stereo kitti2012-000000-PracticalDeepStereo kitti2012-000070-rob501
K := $(KITTI_DEMO_OUT)
KD_LABELS_ARGS = --resize $(KITTI_DEMO_SIZE) --workers $(KITTI_DEMO_WORKERS) --no-progress
KD_ADAPT := $(K)/stereonet-adapt/stereonet.pt
KD_TRAIN_SHARDS := $(K)/shards-raw $(K)/shards-odometry
KD_TRAIN_SHARDS_TOML := "$(K)/shards-raw", "$(K)/shards-odometry"
KD_ARCHS := sparse dense dense-lite
# $(call kd_labels,ROOT_OR_MANIFEST,OUT,DEPTH): `make labels` with the adapted checkpoint (fused)
kd_labels = $(MAKE) --no-print-directory labels KITTI_ROOT=$(1) NEED_ROOT=@true OUT=$(2) DEPTH=$(3) \
	CHECKPOINT=$(if $(filter gt,$(3)),,$(KD_ADAPT)) LABELS_ARGS="$(KD_LABELS_ARGS)"

.PHONY: kitti-demo kitti-labels clean-kitti-demo
# Made by the pattern rules below only: without this make deletes them as intermediate files.
.SECONDARY: $(foreach a,$(KD_ARCHS),$(K)/train-$(a)/summary.json)
kitti-demo: $(K)/REPORT.md

kitti-labels: $(K)/shards-raw/index.json $(K)/shards-odometry/index.json \
	$(foreach r,$(KD_GT_ROOTS),$(K)/gt-frames/fused-$(r)/index.json $(K)/gt-frames/gt-$(r)/index.json)

$(KD_ADAPT):
	@test -d $(KD_RAW) || (echo "$(KD_RAW) does not exist (the real data beside the repository)" >&2; exit 2)
	qseg-pipeline manifest $(KD_RAW) -o $(K)/stereonet-adapt/manifest.csv
	qseg-pipeline stereonet train $(K)/stereonet-adapt/manifest.csv --out $(K)/stereonet-adapt --split all \
		--steps $(KITTI_DEMO_ADAPT_STEPS) $(ADAPT_ARGS) \
		$(if $(wildcard $(K)/stereonet-adapt/last.pt),--resume,--init $(SHIPPED_CKPT))

# The raw drive's split: its last KITTI_DEMO_VAL_FRAMES frames are val (monodepth2 split files).
$(K)/manifest-raw.csv:
	@mkdir -p $(K)/splits
	n=$$(ls $(KD_RAW)/2011_09_26/2011_09_26_drive_0001_sync/image_02/data | wc -l); \
	for i in $$(seq 0 $$((n - 1))); do echo "2011_09_26/2011_09_26_drive_0001_sync $$i l"; done > $(K)/splits/all.txt; \
	head -n $$((n - $(KITTI_DEMO_VAL_FRAMES))) $(K)/splits/all.txt > $(K)/splits/train_files.txt; \
	tail -n $(KITTI_DEMO_VAL_FRAMES) $(K)/splits/all.txt > $(K)/splits/val_files.txt
	qseg-pipeline manifest $(KD_RAW) -o $@ --split-file train=$(K)/splits/train_files.txt \
		--split-file val=$(K)/splits/val_files.txt

$(K)/shards-raw/index.json: $(KD_ADAPT) $(K)/manifest-raw.csv
	$(call kd_labels,$(K)/manifest-raw.csv,$(K)/shards-raw,fused)

$(K)/shards-odometry/index.json: $(KD_ADAPT)
	$(call kd_labels,$(KD_ODOM),$(K)/shards-odometry,fused)

$(K)/gt-frames/fused-%/index.json: $(KD_ADAPT)
	$(call kd_labels,$(REAL_DATA)/$*,$(K)/gt-frames/fused-$*,fused)

$(K)/gt-frames/gt-%/index.json:
	$(call kd_labels,$(REAL_DATA)/$*,$(K)/gt-frames/gt-$*,gt)

KD_GT_FUSED = $(foreach r,$(KD_GT_ROOTS),$(K)/gt-frames/fused-$(r))
KD_GT_GT = $(foreach r,$(KD_GT_ROOTS),$(K)/gt-frames/gt-$(r))

$(K)/train-%/summary.json: $(K)/shards-raw/index.json $(K)/shards-odometry/index.json
	qseg-train fit --set 'data.shards=[$(KD_TRAIN_SHARDS_TOML)]' --set model.arch=$* \
		--set model.encoder=resnet18 --set run.max_steps=$(KITTI_DEMO_STEPS) --set run.threads=$(KITTI_DEMO_THREADS) \
		--no-progress $(KITTI_DEMO_TRAIN_ARGS) --out $(K)/train-$* $(if $(wildcard $(K)/train-$*/last.pt),--resume)

# eval-<arch>-gt.json: against the --depth gt labels of the GT frames; -fused: against their own fused labels.
$(K)/eval-%.json: $(K)/train-%/summary.json $(K)/gt-frames/.complete
	qseg-train eval $(K)/train-$*/last.pt $(foreach s,$(KD_GT_GT),--shards $(s)) --split train --json \
		$(KITTI_DEMO_EVAL_ARGS) > $(K)/eval-$*-gt.json.tmp && mv $(K)/eval-$*-gt.json.tmp $(K)/eval-$*-gt.json
	qseg-train eval $(K)/train-$*/last.pt $(foreach s,$(KD_GT_FUSED),--shards $(s)) --split train --json \
		$(KITTI_DEMO_EVAL_ARGS) > $(K)/eval-$*-fused.json.tmp && mv $(K)/eval-$*-fused.json.tmp $(K)/eval-$*-fused.json
	touch $@

$(K)/gt-frames/.complete: $(foreach d,$(KD_GT_FUSED) $(KD_GT_GT),$(d)/index.json)
	touch $@

$(K)/prior.npz: $(K)/shards-raw/index.json $(K)/shards-odometry/index.json
	$(PYTHON) -m train.kitti_demo_cli prior $(K)

$(K)/scores.json: $(K)/prior.npz $(foreach a,$(KD_ARCHS),$(K)/eval-$(a).json)
	$(PYTHON) -m train.kitti_demo_cli score $(K) --real-data $(REAL_DATA)

$(K)/REPORT.md: $(K)/scores.json
	$(PYTHON) -m train.kitti_demo_cli report $(K)

clean-kitti-demo:
	rm -rf $(K)

# make print-VAR: the value of a variable (for scripts)
print-%:
	@echo $($*)
