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
DEMO_SCENE := calib_data/scenes/water_0.80
demo: $(STAMP)
	$(BIN)/uwrange calibrate calib_data/water --corners 10x7 --square 22mm --medium water \
		--water-index 1.34 -o $(DEMO_OUT)/water_calib.yaml --report-dir $(DEMO_OUT)/calib_report
	$(BIN)/uwrange measure $(DEMO_SCENE)/left.jpg $(DEMO_SCENE)/right.jpg \
		--calib $(DEMO_OUT)/water_calib.yaml --min-distance 0.3 --max-distance 3 \
		--compare-full --out $(DEMO_OUT)/measure
	@echo "truth: $$(python3 -c 'import json;t=json.load(open("$(DEMO_SCENE)/truth.json"))["target"];print("median depth %.1f mm" % (1000*t["median_depth_m"]))')"
	@echo "pictures and result.json in $(DEMO_OUT)/measure, calibration report in $(DEMO_OUT)/calib_report"

# The fast suite (minutes on 2 cores); `make test-slow` runs the tests marked slow (CI runs both).
test: $(STAMP)
	$(BIN)/python -m pytest -m "not slow"

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow

data: $(STAMP)
	$(BIN)/uwrange synth dataset calib_data

# Re-train the bundled segmenter from scratch (the `train` extra: CPU torch + onnx). Four seeded
# stages, the shipped recipe (docs/model-card.md): 9 epochs on random scenes (about 66 min on
# 2 cores), then 6, 3 and 3 epochs with 2000, 3000 and 4500 lab scenes added (46, 29, 32 min),
# then the export with the card's blob filter. Not needed to use uwrange.
MODEL_OUT ?= uwrange/models/uwrange-pipe-deeplabv3p.onnx
CKPT := build/train-cache/uwrange-pipe-deeplabv3p.pt
TRAIN := $(BIN)/python -m uwrange.training.train
model: $(STAMP)
	$(BIN)/pip install -q -e '.[train]'
	$(TRAIN) --out build/model-stage1/uwrange-pipe-deeplabv3p.onnx
	cp $(CKPT) build/stage1.pt
	$(TRAIN) --init build/stage1.pt --lab-images 2000 --lab-val-images 100 --epochs 6 --lr 1.5e-3 \
		--out build/model-stage2/uwrange-pipe-deeplabv3p.onnx
	cp $(CKPT) build/stage2.pt
	$(TRAIN) --init build/stage2.pt --lab-images 3000 --lab-val-images 100 --epochs 3 --lr 8e-4 \
		--out build/model-stage3/uwrange-pipe-deeplabv3p.onnx
	cp $(CKPT) build/stage3.pt
	$(TRAIN) --init build/stage3.pt --lab-images 4500 --lab-val-images 100 --epochs 3 --lr 5e-4 \
		--out build/model-stage4/uwrange-pipe-deeplabv3p.onnx
	$(BIN)/python -m uwrange.training.export $(CKPT) --min-blob-margin 1.5 --out $(MODEL_OUT)
	$(BIN)/python -m uwrange.training.evaluate calib_data/scenes --model $(MODEL_OUT)

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
