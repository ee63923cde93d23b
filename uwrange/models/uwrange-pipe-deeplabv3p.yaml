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
output: {kind: logits, name: logits, min_blob_margin: 1.5}
classes: [background, target]
description: 'uwrange bundled segmenter: man-made underwater targets (pipes, pile legs, cylinders, subsea
  modules) vs. everything else'
training_data:
  source: uwrange.synth ray-traced underwater scenes (uwrange.training.dataset.random_scene)
  train_images: 4000
  train_seeds: [0, 3999]
  air_fraction: 0.25
  val_images: 200
  val_seeds: [1000000, 1000199]
  lab_images: 4500
  lab_seeds: [4000, 8499]
  lab_source: uwrange.training.dataset.lab_scene (pipe before floor, wall, rocks, boxes; half in air)
  lab_val_images: 100
  lab_val_seeds: [1500000, 1500099]
  image_size: [320, 240]
  dataset_version: 3
  varies: target shape/size/pose/distance 0.3-3.5 m (coastal 2.5 m, turbid 1.3 m; at least 1.2 % of the
    focal length across, 0.2-60 % of the image)/material, partial views, distractor rocks, open water/seabed/rock
    wall, clear/coastal/turbid water, light direction, ambient, lamp, exposure, sensor noise
training:
  epochs_run: 3
  best_epoch: 3
  batch: 8
  lr: 0.0005
  seed: 0
  loss: cross-entropy + soft Dice (target)
  augmentation: horizontal flip, zoom 1-1.6x (p 0.4), contrast/gain/offset jitter (uwrange.training.train.augment)
  render_minutes: 5.9
  train_minutes: 26.42
  history:
  - {epoch: 1, loss: 0.1385, val_iou: 0.8759, lab_val_iou: 0.8779, all_val_iou: 0.8763, minutes: 8.43}
  - {epoch: 2, loss: 0.1278, val_iou: 0.8975, lab_val_iou: 0.8871, all_val_iou: 0.8954, minutes: 17.32}
  - {epoch: 3, loss: 0.1186, val_iou: 0.9035, lab_val_iou: 0.8932, all_val_iou: 0.9014, minutes: 26.42}
  command: python -m uwrange.training.train --out build/run-v6/uwrange-pipe-deeplabv3p.onnx --init build/stage3-v5.pt
    --lab-images 4500 --lab-val-images 100 --epochs 3 --lr 5e-4 --max-minutes 32
fine_tuned_from:
  checkpoint: build/stage3-v5.pt
  training_data:
    source: uwrange.synth ray-traced underwater scenes (uwrange.training.dataset.random_scene)
    train_images: 4000
    train_seeds: [0, 3999]
    air_fraction: 0.25
    val_images: 200
    val_seeds: [1000000, 1000199]
    lab_images: 3000
    lab_seeds: [4000, 6999]
    lab_source: uwrange.training.dataset.lab_scene (pipe before floor, wall, rocks, boxes; half in air)
    lab_val_images: 100
    lab_val_seeds: [1500000, 1500099]
    image_size: [320, 240]
    dataset_version: 3
    varies: target shape/size/pose/distance 0.3-3.5 m (coastal 2.5 m, turbid 1.3 m; at least 1.2 % of
      the focal length across, 0.2-60 % of the image)/material, partial views, distractor rocks, open
      water/seabed/rock wall, clear/coastal/turbid water, light direction, ambient, lamp, exposure, sensor
      noise
  training:
    epochs_run: 3
    best_epoch: 3
    batch: 8
    lr: 0.0008
    seed: 0
    loss: cross-entropy + soft Dice (target)
    augmentation: horizontal flip, zoom 1-1.6x (p 0.4), contrast/gain/offset jitter (uwrange.training.train.augment)
    render_minutes: 5.5
    train_minutes: 23.3
    history:
    - {epoch: 1, loss: 0.1717, val_iou: 0.8377, lab_val_iou: 0.8609, all_val_iou: 0.8424, minutes: 7.4}
    - {epoch: 2, loss: 0.16, val_iou: 0.8801, lab_val_iou: 0.8825, all_val_iou: 0.8806, minutes: 15.2}
    - {epoch: 3, loss: 0.1379, val_iou: 0.8855, lab_val_iou: 0.8847, all_val_iou: 0.8853, minutes: 23.3}
    command: python -m uwrange.training.train --out build/run-v5/uwrange-pipe-deeplabv3p.onnx --init build/stage2-v4.pt
      --lab-images 3000 --lab-val-images 100 --epochs 3 --lr 8e-4 --max-minutes 45
  validation_iou: {target: 0.8855, lab: 0.8847, both: 0.8853, note: 'dataset-level IoU at model input
      size on the held-out split (random scenes); lab: held-out lab scenes; the best epoch is chosen on
      both'}
  fine_tuned_from:
    checkpoint: build/stage2-v4.pt
    training_data:
      source: uwrange.synth ray-traced underwater scenes (uwrange.training.dataset.random_scene)
      train_images: 4000
      train_seeds: [0, 3999]
      air_fraction: 0.25
      val_images: 200
      val_seeds: [1000000, 1000199]
      lab_images: 2000
      lab_seeds: [4000, 5999]
      lab_source: uwrange.training.dataset.lab_scene (pipe before floor, wall, rocks, boxes; half in air)
      lab_val_images: 100
      lab_val_seeds: [1500000, 1500099]
      image_size: [320, 240]
      dataset_version: 3
      varies: target shape/size/pose/distance 0.3-3.5 m (coastal 2.5 m, turbid 1.3 m; at least 1.2 % of
        the focal length across, 0.2-60 % of the image)/material, partial views, distractor rocks, open
        water/seabed/rock wall, clear/coastal/turbid water, light direction, ambient, lamp, exposure,
        sensor noise
    training:
      epochs_run: 6
      best_epoch: 6
      batch: 8
      lr: 0.0015
      seed: 0
      loss: cross-entropy + soft Dice (target)
      augmentation: horizontal flip, zoom 1-1.6x (p 0.4), contrast/gain/offset jitter (uwrange.training.train.augment)
      render_minutes: 4.1
      train_minutes: 42.53
      history:
      - {epoch: 1, loss: 0.2848, val_iou: 0.7342, lab_val_iou: 0.6998, all_val_iou: 0.7273, minutes: 7.72}
      - {epoch: 2, loss: 0.2932, val_iou: 0.8063, lab_val_iou: 0.771, all_val_iou: 0.7992, minutes: 14.22}
      - {epoch: 3, loss: 0.2416, val_iou: 0.8307, lab_val_iou: 0.8199, all_val_iou: 0.8285, minutes: 21.45}
      - {epoch: 4, loss: 0.1993, val_iou: 0.8673, lab_val_iou: 0.8399, all_val_iou: 0.8618, minutes: 29.05}
      - {epoch: 5, loss: 0.1752, val_iou: 0.8803, lab_val_iou: 0.8608, all_val_iou: 0.8764, minutes: 35.4}
      - {epoch: 6, loss: 0.1513, val_iou: 0.882, lab_val_iou: 0.8594, all_val_iou: 0.8775, minutes: 42.53}
      command: python -m uwrange.training.train --out build/run-v4/uwrange-pipe-deeplabv3p.onnx --init
        build/base-v3.pt --lab-images 2000 --lab-val-images 100 --epochs 6 --lr 1.5e-3 --max-minutes 60
    validation_iou: {target: 0.882, lab: 0.8594, both: 0.8775, note: 'dataset-level IoU at model input
        size on the held-out split (random scenes); lab: held-out lab scenes; the best epoch is chosen
        on both'}
    fine_tuned_from:
      checkpoint: build/base-v3.pt
      training_data:
        source: uwrange.synth ray-traced underwater scenes (uwrange.training.dataset.random_scene)
        train_images: 4000
        train_seeds: [0, 3999]
        val_images: 200
        val_seeds: [1000000, 1000199]
        image_size: [320, 240]
        dataset_version: 3
        varies: target shape/size/pose/distance 0.3-3.5 m (coastal 2.5 m, turbid 1.3 m; at least 1.2 %
          of the focal length across, 0.2-60 % of the image)/material, partial views, distractor rocks,
          open water/seabed/rock wall, clear/coastal/turbid water, light direction, ambient, lamp, exposure,
          sensor noise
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
validation_iou: {target: 0.9035, lab: 0.8932, both: 0.9014, note: 'dataset-level IoU at model input size
    on the held-out split (random scenes); lab: held-out lab scenes; the best epoch is chosen on both'}
license: Apache-2.0
postprocess: {min_blob_margin: 1.5, chosen_on: 'the two validation splits (320x240): dataset IoU for a
    mean-margin threshold of 0 / 1 / 1.5 / 2 / 3: random 0.9035 / 0.9048 / 0.9070 / 0.9045 / 0.9014, lab
    0.8932 / 0.8939 / 0.8938 / 0.8920 / 0.8846; 1.5 is the best on random scenes, within 0.0001 of the
    best on lab scenes'}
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
onnx_max_abs_diff_vs_torch: 9.0e-06
file_size_bytes: 1507313
speed_ms:
  image_size: [1280, 960]
  threads: 2
  onnxruntime: 1.32.0
  cpu: x86_64
  pre_ms: 2.41
  infer_ms: 6.85
  post_ms: 3.04
  total_ms: 12.31
  note: median of 20 runs of Segmenter.target_mask incl. pre- and post-processing
