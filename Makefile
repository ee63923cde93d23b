# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
DEMO_OUT ?= demo_out

.PHONY: demo test test-slow data model venv clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# The main job on the bundled data: calibrate the rig in water, then range the pipe at 0.8 m
# (segmentation with the bundled ONNX model, SGBM only inside the target, full-frame comparison).
# --force: the demo replaces its own earlier outputs in $(DEMO_OUT) when run again.
DEMO_SCENE := calib_data/scenes/water_0.80
demo: $(STAMP)
	$(BIN)/uwrange calibrate calib_data/water --corners 10x7 --square 22mm --medium water \
		--water-index 1.34 -o $(DEMO_OUT)/water_calib.yaml --report-dir $(DEMO_OUT)/calib_report --force
	$(BIN)/uwrange measure $(DEMO_SCENE)/left.jpg $(DEMO_SCENE)/right.jpg \
		--calib $(DEMO_OUT)/water_calib.yaml --min-distance 0.3 --max-distance 3 \
		--compare-full --out $(DEMO_OUT)/measure --force
	@echo "truth: $$(python3 -c 'import json;t=json.load(open("$(DEMO_SCENE)/truth.json"))["target"];print("median depth %.1f mm" % (1000*t["median_depth_m"]))')"
	@echo "pictures and result.json in $(DEMO_OUT)/measure, calibration report in $(DEMO_OUT)/calib_report"

# The fast suite (minutes on 2 cores); `make test-slow` runs the tests marked slow (CI runs both).
test: $(STAMP)
	$(BIN)/python -m pytest -m "not slow"

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow

data: $(STAMP)
	$(BIN)/uwrange synth dataset --force calib_data

# Re-train the bundled segmenter (the `train` extra: CPU torch + onnx + the ImageNet
# EfficientNet-Lite0 weights package; needs ../shared/data/real-underwater for the composites'
# backgrounds). The shipped recipe (docs/model-card.md, version 0.3): one seeded run, about
# 66 min of training on 2 cores, into build/model/; then the held-out report. Copy the model
# into uwrange/models/ by hand when the report shows it better. Not needed to use uwrange.
MODEL_DIR ?= build/model
SHARED_DATA ?= ../shared/data
model: $(STAMP)
	$(BIN)/pip install -q -e '.[train]'
	# version 0.3: from the ImageNet encoder (about 70 min on 2 cores)
	$(BIN)/python -m uwrange.training.pretrained --backgrounds $(SHARED_DATA)/real-underwater \
		--out $(MODEL_DIR)/v03/uwrange-pipe-deeplabv3p.onnx --train-images 1400 --val-images 150 \
		--rendered-images 1400 --lab-images 1000 --rendered-val-images 200 --lab-val-images 100 \
		--epochs 8 --lr 1e-3 --max-minutes 95 --min-blob-margin 1.5
	# version 0.4 (shipped): 0.3 fine-tuned with the in-air and tank negatives added (about 65 min)
	$(BIN)/python -m uwrange.training.pretrained --backgrounds $(SHARED_DATA)/real-underwater \
		--out $(MODEL_DIR)/uwrange-pipe-deeplabv3p.onnx --init $(MODEL_DIR)/v03/uwrange-pipe-deeplabv3p.onnx \
		--train-images 1400 --val-images 150 --rendered-images 1400 --lab-images 1000 \
		--rendered-val-images 200 --lab-val-images 100 --inair-images 700 --inair-val-images 150 \
		--inair-photos $(SHARED_DATA)/middlebury2003-cones/Cones_left_rgb.tif \
		--inair-val-photos $(SHARED_DATA)/middlebury2003-cones/Cones_right_rgb.tif \
		--epochs 3 --lr 2e-4 --max-minutes 75 --min-blob-margin 1.5
	$(BIN)/python -m uwrange.training.heldout --model $(MODEL_DIR)/uwrange-pipe-deeplabv3p.onnx \
		--real $(SHARED_DATA)/real-underwater --suim $(SHARED_DATA)/suim-samples \
		--stereo $(SHARED_DATA) --json $(MODEL_DIR)/heldout.json

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
