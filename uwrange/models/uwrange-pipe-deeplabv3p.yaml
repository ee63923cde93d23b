format: uwrange-model-card
format_version: 1
model: uwrange-pipe-deeplabv3p.onnx
input:
  name: image
  size: [320, 240]
  layout: NCHW
  color_order: rgb
  dtype: float32
  normalization:
    mean: [127.5, 127.5, 127.5]
    std: [127.5, 127.5, 127.5]
output: {kind: logits, name: logits}
classes: [background, target]
description: 'uwrange bundled segmenter: man-made underwater targets (pipes, pile legs, cylinders, subsea
  modules) vs. everything else'
training_data:
  source: uwrange.synth ray-traced underwater scenes (uwrange.training.dataset.random_scene)
  train_images: 4000
  train_seeds: [0, 3999]
  val_images: 200
  val_seeds: [1000000, 1000199]
  image_size: [320, 240]
  dataset_version: 3
  varies: target shape/size/pose/distance 0.3-3.5 m (coastal 2.5 m, turbid 1.3 m; at least 1.2 % of the
    focal length across, 0.2-60 % of the image)/material, partial views, distractor rocks, open water/seabed/rock
    wall, clear/coastal/turbid water, light direction, ambient, lamp, exposure, sensor noise
training:
  epochs_run: 9
  best_epoch: 8
  batch: 8
  lr: 0.003
  seed: 0
  loss: cross-entropy + soft Dice (target)
  augmentation: horizontal flip, zoom 1-1.6x (p 0.4), contrast/gain/offset jitter (uwrange.training.train.augment)
  render_minutes: 0.2
  train_minutes: 57.54
  history:
  - {epoch: 1, loss: 1.0133, val_iou: 0.4064, minutes: 9.83}
  - {epoch: 2, loss: 0.6004, val_iou: 0.6448, minutes: 18.22}
  - {epoch: 3, loss: 0.4822, val_iou: 0.6616, minutes: 25.89}
  - {epoch: 4, loss: 0.4277, val_iou: 0.6995, minutes: 31.1}
  - {epoch: 5, loss: 0.3736, val_iou: 0.76, minutes: 35.8}
  - {epoch: 6, loss: 0.318, val_iou: 0.8111, minutes: 41.85}
  - {epoch: 7, loss: 0.2748, val_iou: 0.8154, minutes: 47.08}
  - {epoch: 8, loss: 0.2492, val_iou: 0.8344, minutes: 52.35}
  - {epoch: 9, loss: 0.2316, val_iou: 0.8292, minutes: 57.54}
  command: python -m uwrange.training.train --out build/run-v3/uwrange-pipe-deeplabv3p.onnx --input-size
    320x240 --train-images 4000 --val-images 200 --epochs 9 --max-minutes 85
validation_iou: {target: 0.8344, note: dataset-level IoU at model input size on the held-out split}
license: Apache-2.0
architecture:
  name: DeepLabv3+ (Chen et al. 2018), MobileNetV2 backbone, output stride 16, depthwise-separable ASPP
    and decoder
  num_classes: 2
  width: 0.35
  atrous_rates: [6, 12, 18]
  aspp_channels: 96
  low_level_channels: 32
  decoder_channels: 64
onnx_opset: 17
onnx_max_abs_diff_vs_torch: 1.14e-05
file_size_bytes: 1507313
speed_ms:
  image_size: [1280, 960]
  threads: 2
  onnxruntime: 1.32.0
  cpu: x86_64
  pre_ms: 4.61
  infer_ms: 9.92
  post_ms: 2.28
  total_ms: 16.9
  note: median of 20 runs of Segmenter.target_mask incl. pre- and post-processing
