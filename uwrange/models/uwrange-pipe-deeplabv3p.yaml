format: uwrange-model-card
format_version: 1
model: uwrange-pipe-deeplabv3p.onnx
input:
  name: image
  size: [256, 192]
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
  train_images: 800
  train_seeds: [0, 799]
  val_images: 100
  val_seeds: [1000000, 1000099]
  image_size: [256, 192]
  varies: target shape/size/pose/distance 0.4-3.5 m/material, partial views, distractor rocks, open water/seabed/rock
    wall, clear/coastal/turbid water, light direction, ambient, lamp, exposure, sensor noise
training:
  epochs_run: 10
  best_epoch: 9
  batch: 8
  lr: 0.003
  seed: 0
  loss: cross-entropy + soft Dice (target)
  augmentation: horizontal flip
  render_minutes: 0.0
  train_minutes: 7.08
  history:
  - {epoch: 1, loss: 1.7253, val_iou: 0.2124, minutes: 0.62}
  - {epoch: 2, loss: 1.042, val_iou: 0.4212, minutes: 1.24}
  - {epoch: 3, loss: 0.8611, val_iou: 0.4761, minutes: 2.17}
  - {epoch: 4, loss: 0.7726, val_iou: 0.4895, minutes: 3.08}
  - {epoch: 5, loss: 0.7555, val_iou: 0.5047, minutes: 3.78}
  - {epoch: 6, loss: 0.7612, val_iou: 0.52, minutes: 4.39}
  - {epoch: 7, loss: 0.7346, val_iou: 0.5409, minutes: 5.05}
  - {epoch: 8, loss: 0.7102, val_iou: 0.5371, minutes: 5.76}
  - {epoch: 9, loss: 0.6773, val_iou: 0.5575, minutes: 6.37}
  - {epoch: 10, loss: 0.6782, val_iou: 0.5507, minutes: 7.08}
  command: python -m uwrange.training.train --out build/run10/uwrange-pipe-deeplabv3p.onnx --epochs 10
    --max-minutes 16
validation_iou: {target: 0.5575, note: dataset-level IoU at model input size on the held-out split}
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
onnx_max_abs_diff_vs_torch: 6.1e-05
file_size_bytes: 1507313
speed_ms:
  image_size: [1280, 960]
  threads: 2
  onnxruntime: 1.32.0
  cpu: x86_64
  pre_ms: 3.44
  infer_ms: 6.68
  post_ms: 1.38
  total_ms: 11.56
  note: median of 20 runs of Segmenter.target_mask incl. pre- and post-processing
