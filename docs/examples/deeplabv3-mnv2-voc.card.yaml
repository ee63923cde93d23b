# Model card for an external model this project did not make: Google's DeepLabv3 with a
# MobileNetV2 backbone trained on PASCAL VOC 2012 (21 classes), converted from the TFLite demo
# model to ONNX. Use it with:
#   Segmenter("deeplabv3_257_mv_gpu.onnx", "docs/examples/deeplabv3-mnv2-voc.card.yaml")
#   uwrange measure L.png R.png --model deeplabv3_257_mv_gpu.onnx --target person
#   (the card must then be next to the model, named deeplabv3_257_mv_gpu.yaml)
format: uwrange-model-card
format_version: 1
model: deeplabv3_257_mv_gpu.onnx
input:
  name: sub_7
  size: [257, 257]          # width, height in pixels
  layout: NCHW
  color_order: rgb
  dtype: float32
  normalization:            # x' = (x - mean) / std on the 0-255 scale: (x - 127.5) / 127.5
    mean: [127.5, 127.5, 127.5]
    std: [127.5, 127.5, 127.5]
output:
  name: ResizeBilinear_3
  kind: logits              # (1, 21, 257, 257) class scores
classes: [background, aeroplane, bicycle, bird, boat, bottle, bus, car, cat, chair, cow,
          diningtable, dog, horse, motorbike, person, pottedplant, sheep, sofa, train, tvmonitor]
training_data: PASCAL VOC 2012 (land photographs); not trained on underwater images
license: Apache-2.0 (TensorFlow published model)
source: Google TFLite DeepLabv3 demo model (deeplabv3_257_mv_gpu.tflite), converted to ONNX
notes: >-
  A land model: on SUIM diver photographs its person mask overlaps the divers only partly
  (see docs/segmentation.md for the measured IoU).
